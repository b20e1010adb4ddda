"""Write field/data/MY1DMW_CHLORA_2015-01-01.paper-box.FLOAT.TIFF, the crop behind
`chlorophyll:builtin`, from NASA NEO's original 8-day float GeoTIFF.

    python tools/make_chlorophyll_crop.py ../shared/data/neo/MY1DMW_CHLORA_2015-01-01.FLOAT.TIFF

The crop is the paper's box (lon -155.5..-129.5, lat 9..35) plus one 0.5-deg cell on each side
(lon -156..-129, lat 8.5..35.5): 270 x 270 cells of 0.1 deg, the values byte for byte. It is
written as the original is: big-endian float32, LZW, 256 x 256 tiles, its GeoKeyDirectoryTag
unchanged and its ModelTransformationTag moved to the crop's corner (-156, 35.5).
"""
import hashlib
import sys
from pathlib import Path

import numpy as np
import tifffile

BOX_WITH_RING = (-156.0, -129.0, 8.5, 35.5)  # lon_min, lon_max, lat_min, lat_max
OUT = Path(__file__).resolve().parents[1] / "field" / "data" / \
    "MY1DMW_CHLORA_2015-01-01.paper-box.FLOAT.TIFF"


def main(src: str) -> None:
    with tifffile.TiffFile(src) as tif:
        page = tif.pages[0]
        m = np.asarray(page.tags[34264].value, dtype=np.float64)
        geokeys = tuple(int(v) for v in page.tags[34735].value)
        data = page.asarray()
    dlon, lon0, dlat, lat0 = m[0], m[3], m[5], m[7]
    assert m[1] == 0 and m[4] == 0 and dlat < 0 < dlon, "expected a north-up NEO raster"
    lon_min, lon_max, lat_min, lat_max = BOX_WITH_RING
    c0, c1 = round((lon_min - lon0) / dlon), round((lon_max - lon0) / dlon)
    r0, r1 = round((lat_max - lat0) / dlat), round((lat_min - lat0) / dlat)
    crop = np.ascontiguousarray(data[r0:r1, c0:c1])
    m2 = m.copy()
    m2[3], m2[7] = lon0 + c0 * dlon, lat0 + r0 * dlat
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(OUT, crop.astype(">f4"), byteorder=">", photometric="minisblack",
                     compression="lzw", tile=(256, 256), metadata=None, software=False,
                     extratags=[(34264, 12, 16, tuple(m2), True), (34735, 3, len(geokeys), geokeys,
                                                                  True)])
    print(f"{OUT.name}: rows {r0}..{r1 - 1}, columns {c0}..{c1 - 1} of {Path(src).name}, "
          f"{crop.shape[1]} x {crop.shape[0]}, {OUT.stat().st_size} bytes, "
          f"sha256 {hashlib.sha256(OUT.read_bytes()).hexdigest()}")


if __name__ == "__main__":
    main(sys.argv[1])
