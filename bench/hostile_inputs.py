"""Hostile inputs beyond issue 28's list: each case is one `python -m objectmap`
command on a tiny bad input, run as its own process with a timeout, and judged
clean or not from its exit status, its stderr and what it left on disk.

    PYTHONPATH=$PWD .venv/bin/python -m bench.hostile_inputs --out /tmp/hostile

writes docs/experiments/hostile-inputs.md (the table) and OUT/results.json.
The cases themselves are in bench/hostile_cases.py. Cases run one after the
other: the machine is shared, and a case timing out must not be the load of
its neighbours."""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.common import REPO, log
from bench.hostile_cases import Case, build_cases
from objectmap.io.atomic import write_json, write_text

TIMEOUT_S = 20.0
DOC = REPO / "docs" / "experiments" / "hostile-inputs.md"
COMMAND = "PYTHONPATH=$PWD .venv/bin/python -m bench.hostile_inputs --out /tmp/hostile"


@dataclass
class Outcome:
    case: str
    command: str
    code: int | None  # None: killed at the timeout
    seconds: float
    message: str  # the first line of stderr that is not argparse's usage block
    verdict: str
    tail: list[str] = field(default_factory=list)  # stderr's last lines, kept for the cases not clean


def _hashes(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder``: the case's inputs, before and after."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.is_symlink():
            out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def message_lines(stderr: str) -> list[str]:
    """stderr without argparse's usage block (``usage:`` and its indented
    continuation lines), which precedes every argparse error and names nothing."""
    lines, in_usage = [], False
    for line in stderr.splitlines():
        if line.startswith("usage:"):
            in_usage = True
            continue
        if in_usage and line.startswith(" "):
            continue
        in_usage = False
        if line.strip():
            lines.append(line.rstrip())
    return lines


def _refuse(constant: str) -> None:
    raise ValueError(f"{constant} is not JSON")


def _leftovers(case: Case, before: dict[str, str], after: dict[str, str]) -> list[str]:
    """What a command must never leave: temporary files, and JSON it wrote that is not strict
    (an input's own NaN is the case, not a finding)."""
    problems = []
    if case.out is None or not case.out.exists():
        return problems
    root = case.out if case.out.is_dir() else case.out.parent
    for p in root.rglob("*"):
        if p.name.endswith(".tmp") or (p.name.startswith(".") and ".tmp" in p.name):
            problems.append(f"temporary file left: {p.name}")
        elif p.suffix == ".json" and p.is_file() and \
                before.get(rel := str(p.relative_to(case.folder))) != after.get(rel):
            try:
                json.loads(p.read_text(), parse_constant=_refuse)
            except (ValueError, UnicodeDecodeError) as exc:
                problems.append(f"{p.name} is not strict JSON ({exc})")
    return problems


def judge(case: Case, code: int | None, stderr: str, problems: list[str]) -> str:
    """clean = an allowed exit status, no traceback, and on failure one line
    that names the file or field (one of ``case.names``)."""
    if code is None:
        return f"NOT CLEAN: no exit within {TIMEOUT_S:.0f} s"
    if "Traceback" in stderr:
        return "NOT CLEAN: traceback"
    if code not in case.codes:
        return f"NOT CLEAN: exit {code}"
    lines = [ln for ln in message_lines(stderr) if not ln.lower().startswith("warning")]
    if code != 0:
        if not lines:
            return "NOT CLEAN: no message"
        if len(lines) > 1:
            return f"NOT CLEAN: a {len(lines)}-line message"
        if case.names and not any(n.lower() in lines[0].lower() for n in case.names):
            return "NOT CLEAN: the message names none of " + ", ".join(f"`{n}`" for n in case.names)
    if problems:
        return "NOT CLEAN: " + "; ".join(problems)
    return "clean"


def _spawn(case: Case, env: dict[str, str]) -> tuple[int | None, str, float]:
    argv = [sys.executable, "-m", "objectmap", *case.args]
    pre = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"] if case.as_nobody else []
    t0 = time.monotonic()
    # a session of its own, so a timeout can stop the command's own children (a sweep's pool) with it
    proc = subprocess.Popen(pre + argv, cwd=case.folder, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        if case.sigint_after is not None:
            try:
                proc.wait(timeout=case.sigint_after)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=max(0.1, TIMEOUT_S - (time.monotonic() - t0)))
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        code = None
    return code, err.decode("utf-8", "replace"), time.monotonic() - t0


def run_case(case: Case, work: Path, env: dict[str, str]) -> Outcome:
    before = _hashes(case.folder)
    code, stderr, seconds = _spawn(case, env)
    after = _hashes(case.folder)
    written = case.written_path()
    problems = [f"input changed: {name}" for name, digest in before.items()
                if not (written and (case.folder / name).is_relative_to(written)) and after.get(name) != digest]
    problems += _leftovers(case, before, after)
    if case.check is not None:
        problems += case.check()
    lines = message_lines(stderr)
    verdict = judge(case, code, stderr, problems)
    if case.note is not None and code == 0 and (note := case.note()):
        verdict += f"; {note}"
    shown = " ".join(case.args).replace(str(work), "$W")
    return Outcome(case.name, f"objectmap {shown}", code, round(seconds, 1),
                   lines[0].replace(str(work), "$W") if lines else "", verdict,
                   [ln.replace(str(work), "$W") for ln in stderr.splitlines()[-6:]])


def _cell(text: str, limit: int = 170) -> str:
    text = text if len(text) <= limit else text[: limit - 1] + "…"
    return text.replace("|", "\\|").replace("`", "'")


def _commit() -> str:
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True).stdout.strip()
    dirty = " (with uncommitted changes)" if git("status", "--porcelain", "--", "objectmap") else ""
    return git("rev-parse", "--short", "HEAD") + dirty


def render(outcomes: list[Outcome], seconds: float) -> str:
    bad = [o for o in outcomes if not o.verdict.startswith("clean")]
    head = [
        f"# Hostile inputs beyond issue 28 ({time.strftime('%Y-%m-%d')}, commit {_commit()})",
        "",
        f"_Made by `{COMMAND}` (from the repository root; inputs are generated under the `--out` folder, "
        f"shown as `$W`; {len(outcomes)} cases one after another, {seconds:.0f} s)._",
        "",
        f"Each case is one command as its own process, stopped at {TIMEOUT_S:.0f} s (a timeout is a finding). "
        "**clean** means: the exit status is one the case allows (0, 1 or 2; 130 or 2 after Ctrl-C), no "
        "`Traceback`, and on failure a one-line message (argparse's usage block and `warning` lines aside) "
        "naming the file or field; and afterwards no temporary file left, every JSON output strict, no "
        "input file changed. The message column is the first line of stderr after argparse's usage block. "
        "None of these cases is among those issue 28 names.",
        "",
        f"**{len(outcomes) - len(bad)} clean, {len(bad)} not clean.**",
        "",
        "| case | command | exit | first line of stderr | verdict |",
        "| --- | --- | ---: | --- | --- |",
    ]
    rows = [f"| {o.case} | `{_cell(o.command, 140)}` | {'timeout' if o.code is None else o.code} | "
            f"{_cell(o.message)} | {_cell(o.verdict, 240) if o.verdict.startswith('clean') else '**' + _cell(o.verdict) + '**'} |"
            for o in outcomes]
    tails = ["", "## The cases not clean: the last lines of stderr", ""] if bad else []
    for o in bad:
        tails += [f"**{o.case}** ({o.verdict})", "", "```", *(o.tail or ["(no stderr)"]), "```", ""]
    return "\n".join(head + rows + tails).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="work folder for the inputs (emptied first)")
    ap.add_argument("--md", type=Path, default=DOC, help=f"the table (default {DOC.relative_to(REPO)})")
    ap.add_argument("--only", action="append", help="run only these cases (repeatable)")
    args = ap.parse_args(argv)
    work = args.out.resolve()
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    log(f"preparing the inputs in {work}")
    cases = build_cases(work, env)
    if args.only:
        cases = [c for c in cases if c.name in args.only]
    outcomes, t0 = [], time.monotonic()
    for i, case in enumerate(cases, 1):
        o = run_case(case, work, env)
        log(f"{i}/{len(cases)} {case.name}: exit {o.code}, {o.seconds} s, {o.verdict}")
        outcomes.append(o)
    write_json(work / "results.json", [o.__dict__ for o in outcomes])
    write_text(args.md, render(outcomes, time.monotonic() - t0))
    log(f"wrote {args.md} and {work / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
