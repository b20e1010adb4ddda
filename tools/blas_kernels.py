"""Run the floating-point-sensitive tests under each OpenBLAS kernel this processor can run.

OpenBLAS (the BLAS/LAPACK in numpy's and scipy's wheels) picks its kernels by processor at run
time, and the last bits of a BLAS or LAPACK result depend on the kernel; `OPENBLAS_CORETYPE`
forces one, which shows on one machine part of the spread between machines. numpy's own SIMD
code paths (exp, log, sin, ... differ between AVX-512 and AVX2) are a second source:
`--simd` adds a run with numpy's AVX-512 paths disabled (`NPY_DISABLE_CPU_FEATURES`), as on a
processor without AVX-512. docs/fields.md ("Reproducible across machines") says what each result
is expected to keep.

Usage, from the repository root:

    python tools/blas_kernels.py                       # FP_TESTS under Prescott, Nehalem,
                                                       # Sandybridge, Haswell and unset
    python tools/blas_kernels.py --simd                # ... and under numpy without AVX-512
    python tools/blas_kernels.py --kernels Haswell tests/test_gp.py   # chosen kernels and tests
    python tools/blas_kernels.py --suite Haswell       # the whole suite under one kernel

Each run is a separate pytest process (`python -m pytest -q -p no:cacheprovider`); before it, a
probe process reports the kernel OpenBLAS actually selected (threadpoolctl), since an unknown or
unsupported name falls back silently (Prescott is reported as "Katmai", its SSE3 kernels). A
kernel that needs instructions this processor lacks (SkylakeX, Cooperlake, SapphireRapids: AVX-512)
stops the process with SIGILL, so those run only when the processor has them. Exit 0 when every
run passed, 1 otherwise; a summary line per run goes to stdout.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: kernels every x86-64 processor of the last decade runs ("" = OpenBLAS's own choice)
KERNELS = ("Prescott", "Nehalem", "Sandybridge", "Haswell", "")
#: kernels that need AVX-512 (run only where the processor has it)
AVX512_KERNELS = ("SkylakeX", "Cooperlake", "SapphireRapids")
#: the tests that compare floating-point results with pinned values or across two computations
#: (GP algebra, fields, planners, partitions, metrics); tests/test_*.py not listed compare
#: exact integers, strings, messages or process behaviour
FP_TESTS = ("tests/test_random_fields.py", "tests/test_gp.py", "tests/test_crosscov.py", "tests/test_field.py",
            "tests/test_chlorophyll.py", "tests/test_ucb.py", "tests/test_partition.py", "tests/test_mcts.py",
            "tests/test_mcts_kernel.py", "tests/test_bst.py", "tests/test_metrics.py", "tests/test_robot.py")
#: numpy without its AVX-512 code paths (numpy >= 2.4 names them X86_V4, AVX512_ICL, AVX512_SPR)
NO_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"

_PROBE = ("import json, numpy, scipy.linalg; from threadpoolctl import threadpool_info; "
          "print(json.dumps(sorted({i.get('architecture', '?') for i in threadpool_info() "
          "if i.get('user_api') == 'blas'})))")


def _has_avx512() -> bool:
    try:
        return " avx512f " in f" {Path('/proc/cpuinfo').read_text()} ".replace("\n", " ")
    except OSError:
        return False


def _env(kernel: str, simd: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if kernel:
        env["OPENBLAS_CORETYPE"] = kernel
    if simd:
        env["NPY_DISABLE_CPU_FEATURES"] = simd
    return env


def selected(kernel: str, simd: str | None = None) -> str:
    """The kernel(s) OpenBLAS selects under this setting, as threadpoolctl reports them."""
    p = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=_env(kernel, simd),
                       cwd=ROOT, timeout=120)
    if p.returncode != 0:
        return f"probe failed (exit {p.returncode}): {p.stderr.strip().splitlines()[-1:] or ''}"
    return ",".join(json.loads(p.stdout))


def run(kernel: str, tests: list[str], simd: str | None = None, extra: list[str] = ()) -> tuple[int, str]:
    """(pytest's exit code, its last line) for `tests` under `kernel` (and `simd`)."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra, *tests]
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(kernel, simd), cwd=ROOT)
    lines = [ln for ln in p.stdout.strip().splitlines() if ln.strip()]
    if p.returncode != 0:
        sys.stderr.write(p.stdout[-6000:] + p.stderr[-2000:])
    return p.returncode, lines[-1] if lines else p.stderr.strip()[-300:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Run the floating-point-sensitive tests under each OpenBLAS kernel.")
    ap.add_argument("tests", nargs="*", help=f"test files or node ids (default: {len(FP_TESTS)} files, FP_TESTS)")
    ap.add_argument("--kernels", help="comma-separated OPENBLAS_CORETYPE values; 'unset' for OpenBLAS's own "
                                      "choice (default: " + ", ".join(k or "unset" for k in KERNELS) + ")")
    ap.add_argument("--simd", action="store_true", help="also run with numpy's AVX-512 paths disabled")
    ap.add_argument("--suite", metavar="KERNEL", help="run the whole suite (tests/) under this one kernel")
    a = ap.parse_args(argv)
    if a.suite is not None:
        plan = [(a.suite if a.suite != "unset" else "", None)]
        tests = a.tests or ["tests"]
    else:
        ks = [k if k != "unset" else "" for k in a.kernels.split(",")] if a.kernels else list(KERNELS)
        if a.kernels is None and _has_avx512():
            ks.insert(-1, "SkylakeX")
        plan = [(k, None) for k in ks] + ([("", NO_AVX512)] if a.simd else [])
        tests = a.tests or list(FP_TESTS)
    for k, _ in plan:
        if k in AVX512_KERNELS and not _has_avx512():
            sys.stderr.write(f"blas_kernels: {k} needs AVX-512, which this processor lacks (SIGILL)\n")
            return 2
    failed = 0
    for k, simd in plan:
        label = (k or "unset") + (f" + NPY_DISABLE_CPU_FEATURES={simd!r}" if simd else "")
        t0 = time.monotonic()
        rc, last = run(k, tests, simd)
        failed += rc != 0
        print(f"{label:<12} (selected {selected(k, simd)}): {'ok' if rc == 0 else 'FAILED'}: {last} "
              f"[{time.monotonic() - t0:.0f} s]", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
