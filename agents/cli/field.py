"""`hotspot field show`: draw a field and its hotspots, or describe it as JSON."""

from __future__ import annotations

from agents.cli.args import BadInput

OUT = "file"


def add_parser(sub, command) -> None:
    from agents.cli.args import Parser

    fs = command(sub, "field", help="fields")
    fsub = fs.add_subparsers(dest="field_cmd", required=True, parser_class=Parser)
    show = command(fsub, "show", help="draw a field and its hotspots")
    show.add_argument("spec", help="a field spec (docs/fields.md)")
    show.add_argument("--out", default=None, help="the PNG to write")
    show.add_argument("--json", action="store_true", help="print the field's box, extrema and hotspots as JSON")


def main(a) -> int:
    from field.plot import plot_field
    from field.spec import load_field

    if a.out is None and not a.json:
        raise BadInput("field show needs --out FILE.png, --json, or both")
    fld = load_field(a.spec)
    if a.out is not None:
        plot_field(fld, a.out, title=a.spec)
    if a.json:
        import json

        print(json.dumps(field_json(a.spec, fld)))
    else:
        print(f"wrote {a.out}: {fld.name}, max {fld.f_max:.4g} at ({fld.argmax[0]:.2f}, {fld.argmax[1]:.2f})")
    return 0


def field_json(spec: str, fld) -> dict:
    """`field show --json`: what a script needs to know about a field without drawing it."""
    b = fld.box
    return {"spec": spec, "name": fld.name, "units": getattr(fld, "units", None),
            "box": {"lon": [b.lon_min, b.lon_max], "lat": [b.lat_min, b.lat_max], "diagonal": b.diagonal},
            "max": {"value": fld.f_max, "at": [float(v) for v in fld.argmax]},
            "min": {"value": fld.f_min, "at": [float(v) for v in fld.argmin]},
            "hotspots": [[float(x), float(y)] for x, y in fld.hotspots()], "digest": fld.digest()}
