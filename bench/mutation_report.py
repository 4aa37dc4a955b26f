"""`make mutation`: run mutmut over the code the study's claims rest on and print its score.

    python bench/mutation_report.py run [--max-children 2]   # a fresh run, then the summary
    python bench/mutation_report.py summary [--survivors]     # the summary of the last run (mutants/)

mutmut 3 (configured in pyproject.toml's [tool.mutmut]) copies dockxai into mutants/, mutates the
files of SCOPE and judges each mutant by the tests that call its function. This script names the
functions in scope (whole modules, or the listed functions of a module whose other code is out of
scope), runs mutmut on them, and prints per module and in total: mutants, killed, survived,
timeout, other (no test reaches it, suspicious, crashed) and the score, (killed + timeout) /
mutants, with the wall time of the run. docs/mutation.md lists the equivalent mutants. It reads
mutmut's own result files only; it imports neither mutmut nor dockxai.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTANTS = ROOT / "mutants"
LOG = MUTANTS / "mutmut-run.log"

SCOPE: dict[str, tuple[str, ...] | None] = {
    "dockxai/evaluation/paired.py": None,
    "dockxai/evaluation/depth_choice.py": None,
    # The summaries, not the sailing code.
    "dockxai/evaluation/closed_loop.py": ("outcome_summary", "summarize", "outcome_of", "shortest_passing"),
    # What outcome_summary and summarize call.
    "dockxai/evaluation/metrics.py": ("wilson_interval", "rate_summary"),
    "dockxai/evaluation/sequential.py": None,
    "dockxai/stages/_output.py": None,
    # The model loader and its checks, not the text and Graphviz printers.
    "dockxai/trees/export.py": ("checksum", "save_model", "load_model", "read_model_document", "_refuse_constant",
                                "_finite_float", "_one_line", "payload_header", "payload_estimator",
                                "check_leaf_features", "payload_fields", "payload_count", "payload_floats",
                                "holds_non_number", "payload_names"),
    "dockxai/storage.py": None,
}
"""Mutated file -> the functions in scope (None: all of them)."""

STATUS = {1: "killed", 3: "killed", 0: "survived", 36: "timeout", 24: "timeout", -24: "timeout", 152: "timeout",
          255: "timeout"}
"""mutmut's exit codes of a judged mutant (mutmut.stats.status_by_exit_code); any other is `other`."""

COLUMNS = ("mutants", "killed", "survived", "timeout", "other")


def module_name(path: str) -> str:
    return path.removesuffix(".py").replace("/", ".")


def patterns() -> list[str]:
    """mutmut's mutant-name globs of the functions in scope."""
    globs = []
    for path, functions in SCOPE.items():
        module = module_name(path)
        globs += [f"{module}.*"] if functions is None else [f"{module}.x_{name}__mutmut_*" for name in functions]
    return globs


def results() -> dict[str, dict[str, int]]:
    """Exit code of every mutant in scope by file, from mutmut's mutants/<file>.meta."""
    globs = patterns()
    found = {}
    for path in SCOPE:
        meta = MUTANTS / (path + ".meta")
        codes = json.loads(meta.read_text())["exit_code_by_key"] if meta.exists() else {}
        found[path] = {name: code for name, code in codes.items() if any(fnmatch.fnmatchcase(name, g) for g in globs)}
    return found


def counts(codes: dict[str, int]) -> dict[str, int]:
    tally = dict.fromkeys(COLUMNS, 0)
    tally["mutants"] = len(codes)
    for code in codes.values():
        tally[STATUS.get(code, "other")] += 1
    return tally


def score(tally: dict[str, int]) -> str:
    return "-" if tally["mutants"] == 0 else f"{100 * (tally['killed'] + tally['timeout']) / tally['mutants']:.1f} %"


def summary(seconds: float | None = None, survivors: bool = False, cpu: float | None = None, children: int = 2) -> int:
    found = results()
    if not any(found.values()):
        print("no mutation results in mutants/; run `make mutation` first", file=sys.stderr)
        return 1
    width = max(len(p) for p in SCOPE)
    header = f"{'module':<{width}}  " + "  ".join(f"{c:>8}" for c in COLUMNS) + "     score"
    print(header)
    print("-" * len(header))
    total = dict.fromkeys(COLUMNS, 0)
    for path, codes in found.items():
        tally = counts(codes)
        total = {c: total[c] + tally[c] for c in COLUMNS}
        print(f"{path:<{width}}  " + "  ".join(f"{tally[c]:>8}" for c in COLUMNS) + f"  {score(tally):>8}")
    print("-" * len(header))
    print(f"{'total':<{width}}  " + "  ".join(f"{total[c]:>8}" for c in COLUMNS) + f"  {score(total):>8}")
    if seconds is not None:
        print(f"wall time: {int(seconds // 60)} min {int(seconds % 60)} s (mutmut run: mutants, test mapping, "
              "clean run and every mutant)")
    if cpu is not None:
        print(f"CPU time: {int(cpu // 60)} min {int(cpu % 60)} s of mutmut and its processes (about "
              f"{cpu / children / 60:.0f} min of wall time on {children} idle cores)")
    if survivors:
        for codes in found.values():
            for name, code in sorted(codes.items()):
                if code is not None and STATUS.get(code, "other") not in ("killed", "timeout"):
                    print(f"{STATUS.get(code, 'other')}: {name}")
    return 0


def run(max_children: int) -> int:
    """A fresh mutmut run of the functions in scope (its progress goes to mutants/mutmut-run.log)."""
    shutil.rmtree(MUTANTS, ignore_errors=True)
    MUTANTS.mkdir()
    start, before = time.monotonic(), resource.getrusage(resource.RUSAGE_CHILDREN)
    with LOG.open("w") as log:
        done = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children), *patterns()],
                              cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    seconds, after = time.monotonic() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    if done.returncode != 0:
        print(f"mutmut run failed (exit {done.returncode}); see {LOG.relative_to(ROOT)}", file=sys.stderr)
        return done.returncode
    return summary(seconds, cpu=cpu, children=max_children)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run", help="a fresh mutmut run, then the summary")
    run_parser.add_argument("--max-children", type=int, default=2, help="mutants judged at once (default 2)")
    summary_parser = commands.add_parser("summary", help="the summary of the last run")
    summary_parser.add_argument("--survivors", action="store_true", help="also list the mutants not killed")
    arguments = parser.parse_args()
    if arguments.command == "run":
        return run(arguments.max_children)
    return summary(survivors=arguments.survivors)


if __name__ == "__main__":
    sys.exit(main())
