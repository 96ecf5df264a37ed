"""Decision-log ingestion under hostile sizes: time and peak memory, before vs after the bounds (issue 21, item 5).

    python benchmarks/ingest_bounds.py [--before] [--cases 1k 32k 128k 500k dup46] [--timeout 300]
                                       [--out benchmarks/results/ingest_bounds.json]

Each case is a file handed to the engine's ingestion path exactly as ``bots study record`` runs it
(``read_table``, ``table_participants``, ``validate``), each measured in a fresh subprocess:

* ``1k`` / ``32k`` / ``128k`` / ``500k``: a header of the study's nine columns plus that many
  others in all, and 20 data rows of as many fields;
* ``dup46``: a 46 MB log whose 40 distinct participant-days (repr floats, like a simulated log)
  repeat until the file is 46 MB - every row after the first 40 is a duplicate.

Wall time and the process's peak resident memory (``ru_maxrss``, imports and the file's bytes
included; ``rss_before`` is the mark before parsing) are measured without tracing; the peak of the
parse's own allocations with :mod:`tracemalloc` (Python and NumPy) in a second run, made when the
first took under ``--trace-below`` seconds. With
``--before`` the same cases also run against the code of ``git show HEAD:bots_engine/storage/ingest.py``
(loaded into a temporary module), with ``--timeout`` seconds per case - a case that does not
finish by then is reported as such.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

KNOWN = ["participant", "day", "C", "H", "D", "action", "probability", "reward", "disengaged"]
COLUMN_CASES = {"1k": 1_000, "32k": 32_000, "128k": 128_000, "500k": 500_000}
DUP_BYTES = 46 * 1000 * 1000


def make_case(name: str, folder: Path) -> Path:
    path = folder / f"{name}.csv"
    if path.exists():
        return path
    if name in COLUMN_CASES:
        extra = [f"x{j}" for j in range(COLUMN_CASES[name] - len(KNOWN))]
        lines = [",".join(KNOWN + extra)]
        for r in range(20):
            lines.append(",".join([str(r % 4), str(r // 4), "0.5", "0.25", "0.125", "1", "0.25", "1234.5", "0"]
                                  + ["7"] * len(extra)))
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path
    assert name == "dup46", name
    import numpy as np

    rng = np.random.default_rng(0)
    rows = [f"{p},{d},{rng.random()!r},{rng.random()!r},{rng.random()!r},{int(rng.integers(4))},0.25,"
            f"{rng.random() * 9000!r},0\n" for p in range(4) for d in range(10)]
    block = "".join(rows)
    text = ",".join(KNOWN) + "\n" + block * (DUP_BYTES // len(block))
    path.write_text(text, encoding="utf-8")
    return path


def _module(impl: str):
    if impl == "after":
        from bots_engine.storage import ingest

        return ingest
    source = subprocess.run(["git", "show", "HEAD:bots_engine/storage/ingest.py"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout
    tmp = Path(tempfile.mkdtemp()) / "ingest_head.py"
    tmp.write_text(source, encoding="utf-8")
    # named inside the package so that its relative imports (..config, ..study) resolve
    spec = importlib.util.spec_from_file_location("bots_engine.storage._ingest_head", tmp)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _ingest(m, data: bytes) -> dict:
    spec = m.LogSpec(("C", "H", "D"), 10)
    table, errors, warnings = m.read_table(data, spec)
    total = m.error_total(errors)
    if table is not None:
        m.table_participants(table)
        _, more, more_warnings = m.validate(table, spec, range(0, 4), allow_missing=True)
        total += m.error_total(more)
        errors, warnings = list(errors) + list(more), list(warnings) + list(more_warnings)
    return {"table": table is not None, "errors_listed": len(errors), "error_total": max(total, len(errors)),
            "message_bytes": sum(len(e.reason) for e in errors) + sum(len(w) for w in warnings),
            "first": errors[0].reason[:160] if errors else None}


def child(impl: str, path: Path, trace: bool) -> dict:
    m = _module(impl)
    data = path.read_bytes()
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    out = _ingest(m, data)
    out["seconds"] = round(time.perf_counter() - t0, 3)
    if not trace:  # the process's high-water mark: imports and the file's bytes included
        out["rss_peak_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        out["rss_before_mb"] = round(rss_before, 1)
    if trace:
        out["peak_mb"] = round(tracemalloc.get_traced_memory()[1] / 1e6, 1)
        tracemalloc.stop()
    return out


def run_case(impl: str, path: Path, timeout: float, trace_below: float) -> dict:
    def once(trace: bool) -> dict | None:
        try:
            done = subprocess.run([sys.executable, __file__, "--child", impl, str(path)] + (["--trace"] if trace else []),
                                  cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        if done.returncode != 0:
            return {"failed": done.stderr.strip().splitlines()[-1][:200] if done.stderr else f"exit {done.returncode}"}
        return json.loads(done.stdout.strip().splitlines()[-1])

    timed = once(False)
    if timed is None:
        return {"seconds": f"over {timeout:g} s (stopped)", "peak_mb": "not measured"}
    result = dict(timed)
    if "failed" not in timed and timed["seconds"] < trace_below:
        traced = once(True)
        result["peak_mb"] = traced.get("peak_mb", "not measured") if traced else "not measured (trace run too slow)"
    else:
        result["peak_mb"] = "not measured (too slow to trace)"
    result["file_mb"] = round(path.stat().st_size / 1e6, 2)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child", nargs=2, metavar=("IMPL", "FILE"), help=argparse.SUPPRESS)
    ap.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--before", action="store_true", help="also measure the code of HEAD (git show)")
    ap.add_argument("--cases", nargs="*", default=["1k", "32k", "128k", "500k", "dup46"])
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per case before it counts as stopped")
    ap.add_argument("--trace-below", type=float, default=60.0, help="trace memory only when a run took less")
    ap.add_argument("--data", type=Path, default=None, help="folder for the generated files (default: a temp folder)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "ingest_bounds.json")
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], Path(args.child[1]), args.trace)))
        return 0
    folder = args.data or Path(tempfile.mkdtemp(prefix="ingest-bounds-"))
    folder.mkdir(parents=True, exist_ok=True)
    report: dict = {}
    for impl in (["before", "after"] if args.before else ["after"]):
        report[impl] = {}
        for name in args.cases:
            res = run_case(impl, make_case(name, folder), args.timeout, args.trace_below)
            report[impl][name] = res
            print(f"{impl:6s} {name:6s} {res.get('seconds')!s:>22} s  traced peak {res.get('peak_mb')!s:>10} MB  "
                  f"rss {res.get('rss_before_mb', '-')} -> {res.get('rss_peak_mb', '-')} MB  "
                  f"listed {res.get('errors_listed', '-')} of {res.get('error_total', '-')} problems, "
                  f"{res.get('message_bytes', '-')} bytes of messages  {(res.get('first') or '')[:70]}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
