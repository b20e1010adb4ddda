"""Write the shipped chlorophyll crops in field/data/ (`chlorophyll:builtin`, `chlorophyll:builtin-YYYY-MM`)
from NASA NEO's original GeoTIFFs.

    python tools/make_chlorophyll_crop.py ../shared/data/neo/MY1DMW_CHLORA_2015-01-01.FLOAT.TIFF
    python tools/make_chlorophyll_crop.py ../shared/data/neo/MY1DMM_CHLORA_2015-08.TIFF ...

Each crop is the paper's box (lon -155.5..-129.5, lat 9..35) plus one 0.5-deg cell on each side
(lon -156..-129, lat 8.5..35.5): 270 x 270 cells of 0.1 deg, the values byte for byte, written
as the original is: big-endian, LZW, 256 x 256 tiles, its GeoKeyDirectoryTag unchanged and its
ModelTransformationTag moved to the crop's corner (-156, 35.5). A float file stays float32; a
palette file (uint8 indices with a colour map) keeps its colour map and its GDAL_NODATA tag.
The crop of NAME.REST is NAME.paper-box.REST (e.g. MY1DMM_CHLORA_2015-08.paper-box.TIFF).
"""
import hashlib
import sys
from pathlib import Path

import numpy as np
import tifffile

BOX_WITH_RING = (-156.0, -129.0, 8.5, 35.5)  # lon_min, lon_max, lat_min, lat_max
DATA = Path(__file__).resolve().parents[1] / "field" / "data"


def crop_name(src: str) -> str:
    stem, _, rest = Path(src).name.partition(".")
    return f"{stem}.paper-box.{rest}"


def main(src: str) -> None:
    with tifffile.TiffFile(src) as tif:
        page = tif.pages[0]
        m = np.asarray(page.tags[34264].value, dtype=np.float64)
        geokeys = tuple(int(v) for v in page.tags[34735].value)
        palette = page.photometric == 3
        colormap = page.tags[320].value if palette else None
        nodata_tag = page.tags[42113].value if palette and 42113 in page.tags else None
        data = page.asarray()
    dlon, lon0, dlat, lat0 = m[0], m[3], m[5], m[7]
    assert m[1] == 0 and m[4] == 0 and dlat < 0 < dlon, "expected a north-up NEO raster"
    lon_min, lon_max, lat_min, lat_max = BOX_WITH_RING
    c0, c1 = round((lon_min - lon0) / dlon), round((lon_max - lon0) / dlon)
    r0, r1 = round((lat_max - lat0) / dlat), round((lat_min - lat0) / dlat)
    crop = np.ascontiguousarray(data[r0:r1, c0:c1])
    m2 = m.copy()
    m2[3], m2[7] = lon0 + c0 * dlon, lat0 + r0 * dlat
    out = DATA / crop_name(src)
    out.parent.mkdir(parents=True, exist_ok=True)
    extratags = [(34264, 12, 16, tuple(m2), True), (34735, 3, len(geokeys), geokeys, True)]
    if palette:
        if nodata_tag is not None:
            extratags.append((42113, 2, 0, str(nodata_tag), True))
        tifffile.imwrite(out, crop.astype(np.uint8), byteorder=">", photometric="palette",
                         colormap=np.asarray(colormap, dtype=np.uint16), compression="lzw",
                         tile=(256, 256), metadata=None, software=False, extratags=extratags)
    else:
        tifffile.imwrite(out, crop.astype(">f4"), byteorder=">", photometric="minisblack",
                         compression="lzw", tile=(256, 256), metadata=None, software=False,
                         extratags=extratags)
    print(f"{out.name}: rows {r0}..{r1 - 1}, columns {c0}..{c1 - 1} of {Path(src).name}, "
          f"{crop.shape[1]} x {crop.shape[0]}, {out.stat().st_size} bytes, "
          f"sha256 {hashlib.sha256(out.read_bytes()).hexdigest()}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for a in sys.argv[1:]:
        main(a)
