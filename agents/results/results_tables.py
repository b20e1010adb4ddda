"""Tables from experiment JSON (`hotspot experiment ... --json`, its results.json, docs/results-*.json).

One table model, two renderings: Markdown (docs/results.md) and aligned text (the terminal:
`hotspot experiment show FILE.json`, and an experiment's own output). Generic over the JSON: a
row for every metric key the results hold (in their order), a column per method, and the paired
differences of every pair in `paired` (with more than `MAX_PAIRS` pairs, the pairs with the
first method, the table's reference); any statistic a paired entry carries beside `mean_diff`
and `ci95` (`wilcoxon_p`, `p_holm`, ...) is shown, and top-level keys other than the known ones
(`floor`, ...) are listed after the tables. A difference is a *win* (marked `*`, bold in
Markdown) where its 95 % interval excludes zero.

    python -m agents.results.results_tables --write docs/results.md   # regenerate
    python -m agents.results.results_tables --check docs/results.md   # exit 1 if stale
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from agents.plan.config import ConfigError
from agents.results.metric_names import metric_label

#: more pairs than this: only the pairs with the first method are tabled
MAX_PAIRS = 6
#: top-level keys drawn as tables or shown in the heading
KNOWN = {"experiment", "trials", "seeds", "fields", "results", "paired", "paper", "failures", "wall_s", "runs",
         "command", "provenance"}
ROOT = Path(__file__).resolve().parents[2]


class ResultsError(ConfigError):
    """A file that is not an experiment's result JSON (exit 2)."""


# ---------------------------------------------------------------------- cells
def _num(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def mean_cell(r: dict, paper: dict | None) -> str:
    s = f"{_num(r.get('mean'))} ± {_num(r.get('std'))}"
    if r.get("n_censored"):
        s += f" ({r['n_censored']}c)"
    if paper:
        s += f" [{_num(paper.get('mean'))} ± {_num(paper.get('std'))}]"
    return s


def is_win(p: dict) -> bool:
    if "win" in p:  # the file's own call: Holm-adjusted p < 0.05 and an interval excluding zero
        return bool(p["win"])
    lo, hi = p.get("ci95", (0.0, 0.0))
    return lo > 0 or hi < 0


def diff_cell(p: dict) -> str:
    lo, hi = p.get("ci95", (None, None))
    s = f"{p['mean_diff']:+.2f}" + (f" [{lo:+.2f}, {hi:+.2f}]" if lo is not None else "")
    extra = [f"{k.replace('wilcoxon_p', 'p')}={v:.3g}" for k, v in p.items()
             if k not in ("mean_diff", "ci95", "n") and isinstance(v, (int, float)) and not isinstance(v, bool)]
    return s + (f" {' '.join(extra)}" if extra else "")


# ---------------------------------------------------------------------- the table model
def tables(doc: dict, with_paper: bool = True, keys=None) -> list[tuple[str, list[str], list[list[tuple[str, bool]]]]]:
    """[(title, header, rows)] with each cell (text, is_win); `keys`: only these metrics."""
    if not isinstance(doc, dict) or not isinstance(doc.get("results"), dict):
        raise ResultsError("not an experiment result: no 'results' object")
    res, paired = doc["results"], doc.get("paired") or {}
    paper = (doc.get("paper") or {}) if with_paper else {}
    methods = list(res)
    if not methods:
        return []
    keys = keys or list(dict.fromkeys(k for m in methods for k in res[m]))
    out = []
    header = ["metric"] + methods
    rows = [[(metric_label(k), False)] + [(mean_cell(res[m][k], paper.get(m, {}).get(k)), False)
                                          if k in res[m] else ("-", False) for m in methods] for k in keys]
    title = "mean ± std over trials" + (" [the paper's]" if any(paper.values()) else "") + "; (Nc): censored"
    out.append((title, header, rows))
    pairs = list(paired)
    if len(pairs) > MAX_PAIRS:
        pairs = [p for p in pairs if p.split(" vs ")[0] == methods[0]] or pairs[:MAX_PAIRS]
    if pairs:
        pkeys = [k for k in keys if any(k in paired[p] for p in pairs)]
        header = ["metric"] + [p.replace(" vs ", " - ") for p in pairs]
        rows = [[(metric_label(k), False)] + [(diff_cell(paired[p][k]), is_win(paired[p][k]))
                                              if k in paired[p] else ("-", False) for p in pairs] for k in pkeys]
        out.append(("paired difference A - B: mean [95 % bootstrap interval], p-values; * : the interval "
                    "excludes zero", header, rows))
    return out


def extras(doc: dict) -> list[str]:
    """Top-level keys no table shows (e.g. `floor`), one line each, and the failures."""
    lines = [f"{k}: {json.dumps(v, sort_keys=True)}" for k, v in doc.items() if k not in KNOWN]
    if isinstance(doc.get("provenance"), dict):
        lines.append(made_on(doc["provenance"]))
    for f in doc.get("failures") or []:
        lines.append(f"failed: {f.get('method')} seed {f.get('seed')}: {f.get('error')}")
    return lines


def made_on(prov: dict) -> str:
    """One line from an experiment's `provenance` (logs/provenance.py): the BLAS libraries and the
    kernels they selected, numpy's SIMD levels, numba's CPU, the processor, the numerical
    packages' versions. The numbers are bit-identical only where these match (docs/fields.md)."""
    num, ver = prov.get("numerics") or {}, prov.get("versions") or {}
    blas = ", ".join(f"{b.get('internal_api', '?')} {b.get('version', '?')} ({b.get('architecture', '?')} kernels)"
                     for b in num.get("blas") or [] if isinstance(b, dict))
    simd = ", ".join((num.get("numpy_simd") or {}).get("found") or []) or "baseline only"
    pk = ", ".join(f"{k} {ver[k]}" for k in ("numpy", "scipy", "numba") if k in ver)
    return (f"made on: {blas or 'BLAS unknown'}; numpy SIMD {simd}; numba CPU {num.get('numba_cpu', '?')}; "
            f"{num.get('cpu', '?')} ({num.get('machine', '?')}); {pk}")


def heading(doc: dict) -> str:
    parts = [str(doc.get("experiment", "?"))]
    if doc.get("trials") is not None:
        parts.append(f"{doc['trials']} trials")
    seeds = doc.get("seeds") or []
    if seeds:
        parts.append(f"seeds {seeds[0]}..{seeds[-1]}")
    fields = doc.get("fields") or []
    names = [f.get("field") for f in fields if isinstance(f, dict)]
    if names and len(set(names)) > 1:
        parts.append(f"fields {names[0]}..{names[-1]}")
    elif names:
        parts.append(f"field {names[0]}")
    return ", ".join(parts)


# ---------------------------------------------------------------------- renderings
def markdown(doc: dict) -> str:
    out = []
    for title, header, rows in tables(doc):
        out += [f"*{title}*", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        out += ["| " + " | ".join(f"**{t}**" if w else t for t, w in row) + " |" for row in rows]
        out.append("")
    ex = extras(doc)
    if ex:
        out += [f"- {line}" for line in ex] + [""]
    return "\n".join(out)


def text(doc: dict, keys=None, paired_only: bool = False) -> str:
    """Aligned columns for a terminal; wins end with ' *'. `paired_only`: the paired table alone
    (an experiment prints its own means table first)."""
    out = [] if paired_only else [heading(doc)]
    for title, header, rows in tables(doc, keys=keys)[1 if paired_only else 0:]:
        cells = [header] + [[t + (" *" if w else "") for t, w in row] for row in rows]
        widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
        out += ["", title]
        for r in cells:
            out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    out += extras(doc)
    return "\n".join(out).strip("\n")


def load(path) -> dict:
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise ResultsError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ResultsError(f"{path}: not JSON ({type(e).__name__}: {str(e).splitlines()[0][:80]})") from None
    if not isinstance(doc, dict) or not (isinstance(doc.get("results"), dict) or isinstance(doc.get("runs"), dict)):
        raise ResultsError(f"{path}: not an experiment's result JSON (no 'results')")
    return doc


def _subdocs(doc: dict) -> list[tuple[str, dict]]:
    """A file holding several runs (`runs` {name: result}) is each of them in turn."""
    if isinstance(doc.get("runs"), dict):
        return [(f"{doc.get('experiment', '')} = {k}".strip(), v) for k, v in doc["runs"].items()]
    return [("", doc)]


def show_text(doc: dict) -> str:
    return "\n\n".join((f"== {name}\n" if name else "") + text(d) for name, d in _subdocs(doc))


def show_main(file: str | None) -> int:
    """`hotspot experiment show FILE.json`."""
    if not file:
        raise ResultsError("experiment show needs a result file: hotspot experiment show FILE.json")
    doc = load(file)
    sys.stdout.write(show_text(doc) + "\n")
    return 0


# ---------------------------------------------------------------------- docs/results.md
def commands(path: Path) -> list[tuple[str, str]]:
    """docs/results-commands.txt: '== NAME: COMMAND' lines, in order."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("== ") and ":" in line:
            name, cmd = line[3:].split(":", 1)
            out.append((name.strip(), cmd.strip()))
    return out


def _json_for(docs: Path, name: str) -> Path | None:
    for cand in (docs / f"results-{name}.json", docs / f"results-{name}-seeds0-14.json"):
        if cand.exists():
            return cand
    return None


def results_md(docs: Path = ROOT / "docs") -> str:
    """docs/results.md from docs/results-commands.txt and the committed docs/results-*.json alone."""
    out = ["# Results", "",
           "Generated by `python -m agents.results.results_tables --write docs/results.md` from the committed",
           "`docs/results-*.json`; never edit by hand (tests/test_results_doc.py checks it). Each section's command",
           "made its JSON (`docs/results-commands.txt`); `hotspot experiment show FILE.json` prints the same tables on",
           "a terminal. Means ± sample std over seeded trials, the paper's numbers in brackets; every method of a",
           "table runs on the same trials, so the paired differences A - B are over trials (95 % percentile",
           "bootstrap interval, Wilcoxon signed-rank p); **bold**: a win, the interval excludes zero. Metrics and",
           "units: README \"Metrics\". What the tables mean against the paper:",
           "[notes/paper-comparison.md](notes/paper-comparison.md); like for like: [science.md](science.md).", "",
           "Files made under the current defaults carry Holm-adjusted p (`p_holm`); there a win needs",
           "p_holm < 0.05 and an interval excluding zero. Files made before them say so in their section.", ""]
    seen = set()
    entries = commands(docs / "results-commands.txt")
    for name, cmd in entries:
        path = _json_for(docs, name)
        if path is None:
            continue
        seen.add(path.name)
        out += _section(name, path, cmd)
    for path in sorted(docs.glob("results-*.json")):
        if path.name not in seen:
            doc = json.loads(path.read_text(encoding="utf-8"))
            out += _section(path.stem.removeprefix("results-"), path, doc.get("command"))
    return "\n".join(out).rstrip() + "\n"


#: what a result file made before the current science defaults stands for
EARLIER_DEFAULTS = ("Made under the earlier defaults (GP-MCTS rollouts of the mission's remaining budget, "
                    "redrawn at the walls, for one robot and fleets alike; fleet curves pooled from every "
                    "robot's samples; no Holm correction, so a bold win is an interval excluding zero): "
                    "not yet regenerated (python tools/regenerate.py).")


def earlier_defaults(doc: dict) -> bool:
    """A result file made before the rollout readings and Holm's correction existed: its
    statistics carry no `p_holm` and its methods name no rollout reading."""
    text = json.dumps(doc)
    return "p_holm" not in text and "rollout" not in text


def _section(name: str, path: Path, cmd: str | None) -> list[str]:
    doc = json.loads(path.read_text(encoding="utf-8"))
    out = [f"## {name}", ""]
    if cmd:
        out += ["```", cmd, "```", ""]
    out += [f"`{path.name}`", ""]
    if earlier_defaults(doc):
        out += [f"*{EARLIER_DEFAULTS}*", ""]
    for sub, d in _subdocs(doc):
        if sub:
            out += [f"### {sub}", ""]
        out += [heading(d) + ".", "", markdown(d)]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="docs/results.md from the committed result JSON")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", metavar="FILE", help="write the generated Markdown to FILE")
    g.add_argument("--check", metavar="FILE", help="exit 1 if FILE is not what the generator makes")
    g.add_argument("--show", metavar="JSON", help="print one result file's tables as text")
    a = ap.parse_args(argv)
    if a.show:
        print(show_text(load(a.show)))
        return 0
    md = results_md()
    if a.write:
        Path(a.write).write_text(md, encoding="utf-8")
        return 0
    return 0 if Path(a.check).read_text(encoding="utf-8") == md else 1


if __name__ == "__main__":
    sys.exit(main())
