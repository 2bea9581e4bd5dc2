"""The package's comments and docstrings are the project's own account: they say what and why.

Machine timings ("5.4 ms against 15.5 ms", "~15 s the first time") belong in the README's
Performance notes and in the benchmarks' output, never in a comment or a docstring of ``lqh/``;
a reference to ``docs/method.md §N`` or to a README section names one that exists.

Comments come from :mod:`tokenize`, docstrings (every string statement) from :mod:`ast`; other
strings are code (a CLI help text may say "2 s"). A block of consecutive comment lines, or a
docstring, is read as one text with its line breaks and comment marks removed, so a number and
its unit on two lines are one timing.
"""
import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "lqh"
FILES = sorted(str(p.relative_to(ROOT)) for p in PKG.rglob("*.py"))

#: A number with a unit of time: "5.4 ms", "~15 s", "1,543 ms", "10 us", "3 seconds"; not a
#: subscript or a name's digits ("||U_i||_2 s.t.", "x2"), nor "s.t.".
TIMING = re.compile(r"(?<![\w.])\d(?:[\d.,]*\d)?\s?(?:ms|µs|us|ns|s|secs?|seconds?|milliseconds?|minutes?)\b"
                    r"(?!\.\w)")

def prose(source):
    """``(first line, text)`` of every docstring and every block of consecutive comment lines of
    ``source``, each text on one line (whitespace runs, line breaks and ``#`` marks collapsed)."""
    blocks, last = [], None
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            text = tok.string.lstrip("#:").strip()
            if last is not None and tok.start[0] == last + 1 and blocks:
                blocks[-1][1].append(text)
            else:
                blocks.append((tok.start[0], [text]))
            last = tok.start[0]
    out = [(line, " ".join(parts)) for line, parts in blocks]
    for node in ast.walk(ast.parse(source)):
        if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)):
            out.append((node.lineno, node.value.value))
    return sorted((line, " ".join(text.split())) for line, text in out)


def timings(source):
    """``(line, timing, text)`` for each comment block or docstring of ``source`` that carries a timing."""
    return [(line, m.group(0), text) for line, text in prose(source) for m in [TIMING.search(text)] if m]


def test_no_comment_or_docstring_carries_a_machine_timing():
    found = [f"{f}:{line}: {hit!r} in: {text[:160]}"
             for f in FILES
             for line, hit, text in timings((ROOT / f).read_text())]
    assert not found, ("timings belong in the README's Performance notes or the benchmarks' output; "
                       "say the reason here instead:\n" + "\n".join(found))


PLANTED = '''
"""A module docstring: SuperLU takes 5.4 ms, and COLAMD 15.5
ms."""
import argparse

LIMIT = 3        # one-shot commands: loading numba costs
                 # ~1.5 s per process


def f(x):
    """Solved in 266ms on the horse."""
    # the first compile took 45 seconds
    return x
'''

CLEAN = '''
"""Times are seconds (``*_s``); ``cancel_after`` is in seconds. ``k_i + 2`` entries, 3 x 3 blocks,
a 2% drag, 1e-12 of the largest value, 10,242 vertices, docs/method.md §5, Lemma 3.1,
``||U_i||_2 s.t. U_C = P``."""
import argparse

parser = argparse.ArgumentParser()
parser.add_argument("--wait", help="wait 2 s between frames")     # help texts are code
STATUS = f"solved in {1.5:.0f} ms"                               # and so are messages
TIMEOUT_S = 600                                                  # seconds a step may take


def g(seconds):
    """``seconds`` : wall time of the solve, in seconds (O(n) per call)."""
    return seconds
'''


def test_the_check_finds_planted_timings_and_nothing_else():
    hits = timings(PLANTED)
    assert [(line, hit) for line, hit, _ in hits] == [(2, "5.4 ms"), (6, "1.5 s"), (11, "266ms"), (12, "45 seconds")]
    assert timings(PLANTED.replace("5.4 ms, and ", ""))[0][1] == "15.5 ms"      # a unit on the next line
    assert timings(CLEAN) == []


# ----- references to docs/method.md and to the README -----------------------------------------

METHOD = (ROOT / "docs" / "method.md").read_text()
README = (ROOT / "README.md").read_text()


def _method_sections():
    """{N: text of section §N} of docs/method.md."""
    parts = re.split(r"^## §(\d+) ", METHOD, flags=re.M)
    return {int(n): body for n, body in zip(parts[1::2], parts[2::2])}


def _citations():
    for f in FILES:
        for line, text in prose((ROOT / f).read_text()):
            yield f, line, text


def test_method_citations_name_sections_that_exist():
    sections = _method_sections()
    assert set(sections) == set(range(1, 9))
    bad = []
    for f, line, text in _citations():
        for m in re.finditer(r"docs/method\.md §(\d+)(?:, \"([^\"]+)\")?", text):
            n, name = int(m.group(1)), m.group(2)
            if n not in sections:
                bad.append(f"{f}:{line}: §{n} does not exist")
            elif name and not re.search(rf"^### {re.escape(name)}$|\*\*{re.escape(name)}\.\*\*",
                                        sections[n], flags=re.M):
                bad.append(f"{f}:{line}: §{n} has no part {name!r}")
    assert not bad, "\n".join(bad)


def test_readme_references_name_parts_that_exist():
    bad = []
    for f, line, text in _citations():
        for m in re.finditer(r"README(?:'s)?,? \"([^\"]+)\"", text):
            name = m.group(1)
            if not re.search(rf"^## {re.escape(name)}$|\*\*{re.escape(name)}\.\*\*", README, flags=re.M):
                bad.append(f"{f}:{line}: the README has no {name!r}")
    assert not bad, "\n".join(bad)
