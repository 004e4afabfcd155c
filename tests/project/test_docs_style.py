"""The docs are a reference, not a lab notebook.

README.md, docs/**/*.md and benchmarks/*.md state current facts: no commit hashes (git has
the history), no issue numbers (the tracker is not the docs), no first-person working notes.
README.md is the front door and stays short. Fenced code blocks are checked too: a command
or a printed table with a hash in it dates as fast as prose.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README_MAX_LINES = 250

# 7-40 hex characters, at least one digit and one letter, standing alone as a word
# (not inside a longer hex run, a path, an identifier or a colour like #1f77b4 of 6)
COMMIT_HASH = re.compile(
    r"(?<![\w./-])(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}(?![\w/-])")
ISSUE_NUMBER = re.compile(
    r"\bissues? \d+|(?<![\w&/])#\d+\b|\(Deliver \d+\)", re.IGNORECASE)
WORKING_NOTE = re.compile(
    r"\bthis run\b|\bthis session\b|\bof mine\b|\bwe measured\b|\bI measured\b"
    r"|(?<![^\s(])I(?=[\s'’])"           # the pronoun as a word ("I could", "I'd"), not 0.01·I
    r"|\bmy\b|\bour\b|\bwe\b",
    re.IGNORECASE)
# a benchmark's printed header names the process it ran in, not a session of work
ALLOWED_NOTES = re.compile(r"matmul (?:rates )?in this run", re.IGNORECASE)


def doc_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
             *sorted((ROOT / "benchmarks").glob("*.md"))]
    return [f for f in files if f.is_file()]


def _notes(line: str) -> list[str]:
    masked = ALLOWED_NOTES.sub(lambda m: " " * len(m.group(0)), line)
    hits = []
    for m in WORKING_NOTE.finditer(masked):
        word = m.group(0)
        if word.lower() == "i" and word != "I":
            continue                     # the pronoun is a capital: a lone "i" is an index
        hits.append(word)
    return hits


def style_problems(text: str) -> list[str]:
    """Every hash, issue number and working note in ``text``, as 'line N: kind: match'."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        out += [f"line {n}: commit hash: {m.group(0)}" for m in COMMIT_HASH.finditer(line)]
        out += [f"line {n}: issue number: {m.group(0)}" for m in ISSUE_NUMBER.finditer(line)]
        out += [f"line {n}: working note: {w}" for w in _notes(line)]
    return out


# --- the matcher itself: it catches each kind and passes what is allowed ----------------

@pytest.mark.parametrize("text", [
    "measured at 251626b on the Xeon",
    "(commit c5904f1)",
    "the tree of 4e28951a0c",
    "see issue 12 for the runs",
    "Issues 36-38 moved it",
    "as #38 asked",
    "the fit wall (Deliver 2)",
    "nothing else of mine running",
    "timed in this session",
    "this run took 20 s",
    "I could not measure it here",
    "which I'd rerun",
    "we measured 3 ms",
    "our development copy",
])
def test_the_matcher_catches_each_kind(text):
    assert style_problems(text), text


@pytest.mark.parametrize("text", [
    "`ort.InferenceSession` with one intra-op thread",
    "pytest builds its session fixtures once",
    "a sha256 digest: 9f86d081884c7d659a2feaa0c55ad015a3bf4f1b2b0b822cd15d6c15b0f00a08",
    "a colour #1f77b4 and the hex 0x7fffffff",
    "deadbeef has no digit, 12345678 no letter",
    "`score=patch_max` on `VID68`, 1e-5 and 2.5e-3",
    "Matmul rates in this run: fp32 2048^3 122.4 GFLOP/s",
    "members/<i>_<preset>, with `i` an index; i in range(3)",
    "covariance + 0.01·I (PaDiM's)",
    "the run's directory, the paper's Figure 4; model=resae",
])
def test_the_matcher_passes_what_is_allowed(text):
    assert style_problems(text) == []


# --- the docs --------------------------------------------------------------------------

def test_the_docs_hold_no_hash_issue_number_or_working_note():
    found = {f.relative_to(ROOT).as_posix(): style_problems(f.read_text(encoding="utf-8"))
             for f in doc_files()}
    found = {k: v for k, v in found.items() if v}
    assert found == {}, "\n".join(f"{k}: {p}" for k, v in found.items() for p in v)


def test_the_docs_are_found():
    names = {f.relative_to(ROOT).as_posix() for f in doc_files()}
    assert {"README.md", "docs/results.md", "docs/install.md"} <= names


def test_the_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"
    assert "make test" in lines, "README's Test section names the command CI runs"
