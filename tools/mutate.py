#!/usr/bin/env python3
"""Mutation check: plausible one-line bugs that the test suite must catch.

Each entry of ``tools/mutations.yaml`` names a file, an exact text ``old`` that
must occur exactly once in it, its replacement ``new`` (the bug) and the tests
that must fail with it. For every mutation this script writes the mutated file
into a scratch copy of the repository, runs those tests there with pytest, and
puts the file back. It fails (exit 1) if any mutation survives (its tests pass)
or no longer applies (``old`` is not found once: the code changed, so update
the entry to the new code), and exits 2 on a broken list or test selection.
The checkout itself is never modified.

Usage::

    python tools/mutate.py [--list tools/mutations.yaml] [--only ID ...] [--no-baseline]
                           [--timeout S] [--keep] [--check]

``make mutate`` runs it with the venv's python.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_LIST = ROOT / "tools" / "mutations.yaml"
FIELDS = ("id", "file", "old", "new", "tests", "why")


class ListError(Exception):
    """The mutation list is malformed or an entry no longer applies."""


@dataclass(frozen=True)
class Mutation:
    """One text substitution and the tests that must kill it."""

    id: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]
    why: str

    def apply(self, text: str) -> str:
        """The mutated file text; ListError if ``old`` does not occur exactly once."""
        count = text.count(self.old)
        if count != 1:
            where = "not found" if count == 0 else f"found {count} times"
            raise ListError(
                f"mutation '{self.id}' no longer applies: its 'old' text is {where} in "
                f"{self.file} (the code changed: update the entry in tools/mutations.yaml)\n"
                f"    old: {self.old!r}")
        return text.replace(self.old, self.new)


def load_mutations(path: Path) -> list[Mutation]:
    """Parse and check the list (fields, unique ids, files and test paths that exist)."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ListError(f"{path}: cannot read the mutation list ({exc})") from None
    if not isinstance(data, list) or not data:
        raise ListError(f"{path}: expected a non-empty YAML list of mutations")
    out, seen = [], set()
    for i, entry in enumerate(data):
        if not isinstance(entry, dict) or set(entry) != set(FIELDS):
            got = sorted(entry) if isinstance(entry, dict) else type(entry).__name__
            raise ListError(f"{path}: entry {i} must have exactly the keys {FIELDS}, got {got}")
        tests = entry["tests"]
        if isinstance(tests, str):
            tests = [tests]
        m = Mutation(str(entry["id"]), str(entry["file"]), str(entry["old"]), str(entry["new"]),
                     tuple(str(t) for t in tests), str(entry["why"]))
        if m.id in seen:
            raise ListError(f"{path}: duplicate mutation id '{m.id}'")
        seen.add(m.id)
        if m.old == m.new:
            raise ListError(f"mutation '{m.id}': 'new' equals 'old'")
        if not (ROOT / m.file).is_file():
            raise ListError(f"mutation '{m.id}' no longer applies: {m.file} does not exist")
        for prev, t in zip(("",) + m.tests[:-1], m.tests):
            if t.startswith("-") or prev in ("-k", "-m"):  # pytest options (-k EXPR)
                continue
            test_file = t.split("::", 1)[0]
            if not (ROOT / test_file).is_file():
                raise ListError(f"mutation '{m.id}': test file {test_file} does not exist")
        out.append(m)
    return out


def scratch_copy(dest: Path) -> None:
    """Copy the working tree (tracked and untracked, not ignored) to ``dest``."""
    try:
        files = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT, check=True, capture_output=True).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError):
        files = None
    if files is None:  # not a git checkout: everything but the usual caches
        skip = shutil.ignore_patterns(".git", ".venv*", "__pycache__", ".pytest_cache",
                                      ".ruff_cache", "build", "log")
        shutil.copytree(ROOT, dest, dirs_exist_ok=True, symlinks=True, ignore=skip)
        return
    for name in filter(None, files):
        src = ROOT / name
        if not src.is_file():  # deleted in the working tree but still in the index
            continue
        target = dest / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)


def run_tests(copy: Path, tests: tuple[str, ...], timeout: float) -> tuple[int | None, str]:
    """(pytest exit code or None on timeout, output tail) for ``tests`` inside ``copy``."""
    env = dict(os.environ, PYTHONPATH=str(copy) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONDONTWRITEBYTECODE="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
           "-W", "ignore::DeprecationWarning", *tests]
    try:
        res = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True,
                             timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return None, f"timeout after {timeout:g} s"
    lines = (res.stdout + res.stderr).strip().splitlines()
    return res.returncode, "\n".join(lines[-15:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--list", type=Path, default=DEFAULT_LIST, help="mutation list (YAML)")
    ap.add_argument("--only", nargs="+", metavar="ID", help="run only these mutations")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the unmutated run of the selected tests (when they just passed)")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="seconds per pytest run; a mutation that hangs its tests counts as "
                         "killed (default 600)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copy (path printed)")
    ap.add_argument("--check", action="store_true",
                    help="only check that every entry still applies (no tests run)")
    args = ap.parse_args(argv)

    try:
        mutations = load_mutations(args.list)
        if args.only:
            unknown = set(args.only) - {m.id for m in mutations}
            if unknown:
                raise ListError(f"unknown mutation id(s): {', '.join(sorted(unknown))}")
            mutations = [m for m in mutations if m.id in args.only]
        originals = {m.file: (ROOT / m.file).read_text() for m in mutations}
        stale = []
        for m in mutations:  # every entry must apply before anything runs
            try:
                m.apply(originals[m.file])
            except ListError as exc:
                stale.append(str(exc))
        if stale:
            print("\n".join(stale), file=sys.stderr)
            print(f"mutate: {len(stale)} mutation(s) no longer apply", file=sys.stderr)
            return 1
        if args.check:
            print(f"mutate: all {len(mutations)} mutations apply")
            return 0
    except ListError as exc:
        print(f"mutate: {exc}", file=sys.stderr)
        return 2

    tmp = Path(tempfile.mkdtemp(prefix="crank_sim_mutate_"))
    copy = tmp / ROOT.name
    try:
        scratch_copy(copy)
        start = time.monotonic()
        if not args.no_baseline:
            # plain selections in one run; those with options (-k EXPR) each on their own
            plain = tuple(dict.fromkeys(t for m in mutations for t in m.tests
                                        if not any(x.startswith("-") for x in m.tests)))
            runs = ([plain] if plain else []) + list(dict.fromkeys(
                m.tests for m in mutations if any(x.startswith("-") for x in m.tests)))
            for selection in runs:
                rc, tail = run_tests(copy, selection, args.timeout * 2)
                if rc != 0:
                    print(f"mutate: the selected tests fail without any mutation (exit {rc}:"
                          f" {' '.join(selection)}):\n{tail}", file=sys.stderr)
                    return 2
            print(f"baseline: the selected tests pass ({time.monotonic() - start:.0f} s)")
        survived, errors = [], []
        width = max(len(m.id) for m in mutations)
        for m in mutations:
            target = copy / m.file
            t0 = time.monotonic()
            target.write_text(m.apply(originals[m.file]))
            try:
                rc, tail = run_tests(copy, m.tests, args.timeout)
            finally:
                target.write_text(originals[m.file])
            if rc == 0:
                verdict = "SURVIVED"
                survived.append((m, tail))
            elif rc in (1, 2, None):  # 2: the mutated module broke collection (import)
                verdict = {1: "killed", 2: "killed (collection)", None: "killed (timeout)"}[rc]
            else:  # 3 internal error, 4 usage error (unknown test id), 5 nothing collected
                verdict = f"ERROR (pytest exit {rc})"
                errors.append((m, tail))
            print(f"{m.id:<{width}}  {verdict:<17} {time.monotonic() - t0:6.1f} s  {m.file}",
                  flush=True)
        total = time.monotonic() - start
        print(f"mutate: {len(mutations)} mutations, {len(mutations) - len(survived) - len(errors)}"
              f" killed, {len(survived)} survived, {len(errors)} errors ({total:.0f} s)")
        for m, _tail in survived:
            print(f"\nSURVIVED {m.id} ({m.file}): {m.why}\n    {m.old!r} -> {m.new!r}\n"
                  f"    tests that should have failed: {' '.join(m.tests)}", file=sys.stderr)
        for m, tail in errors:
            print(f"\nERROR {m.id}: the test selection did not run cleanly:\n{tail}",
                  file=sys.stderr)
        return 1 if survived or errors else 0
    finally:
        if args.keep:
            print(f"scratch copy kept at {copy}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
