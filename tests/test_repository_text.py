"""The repository speaks of the software to its users: its docs, code comments and
docstrings hold no work-log vocabulary (numbered work periods, issue numbers, the first
person), no paths of the machine a figure was made on or scratch scripts, and no
references to files outside the repository."""
from __future__ import annotations

import ast
import io
import os
import re
import subprocess
import tokenize

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
THIS = os.path.relpath(os.path.abspath(__file__), ROOT)

ORDINALS = ("first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|"
            "thirteenth|fourteenth|fifteenth|sixteenth|seventeenth|eighteenth|nineteenth|twentieth")
RULES = {
    "a numbered work period": re.compile(rf"\bsessions? \d+|\bround \d+\b|\b(?:{ORDINALS}) round\b", re.I),
    "an issue number": re.compile(r"\bissues? #?\d+|(?<![\w&/])#\d+\b", re.I),
    "the first person": re.compile(r"\b(?:I|I'm|I've|I'd|me|my|we|We|we're|we've|our|Our|us)\b(?!/O)"),
    "a machine path": re.compile(r"(?<![\w.])/(?:tmp|work|root|home)/|(?<![\w.])/tmp\b"),
    "a scratch script": re.compile(r"\bscratch script|\b(?:a|one) (?:/tmp )?script \(not committed\)", re.I),
    "a file outside the repository": re.compile(r"\.\./shared\b|\bDESIGN\.md\b"),
    "a remark on which machine was lent": re.compile(r"\b(?:was|were|is|not) lent\b|\bno GPU was\b", re.I),
}
# Prose the rules read: Markdown files whole, and the comments and docstrings of Python
# files (other strings are values: a struct format "<I", a test's temporary folder).
TEXT_SUFFIXES = (".md",)


def _tracked_files() -> list[str]:
  try:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    return [f for f in out.splitlines() if os.path.isfile(os.path.join(ROOT, f))]
  except (OSError, subprocess.CalledProcessError):  # not a git checkout: walk the tree
    files = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
      dirnames[:] = [d for d in dirnames if not d.startswith(".") and d not in ("runs", "build", "__pycache__")]
      files += [os.path.relpath(os.path.join(dirpath, f), ROOT) for f in filenames]
    return files


def _prose(path: str, root: str = ROOT) -> list[tuple[int, str]]:
  """(line number, text) of what the rules read in `path`."""
  with open(os.path.join(root, path), encoding="utf-8") as f:
    text = f.read()
  if path.endswith(TEXT_SUFFIXES):
    return list(enumerate(text.splitlines(), 1))
  out = []
  for tok in tokenize.generate_tokens(io.StringIO(text).readline):
    if tok.type == tokenize.COMMENT:
      out.append((tok.start[0], tok.string))
  for node in ast.walk(ast.parse(text)):
    if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
      first = node.body[0]
      if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        out += [(first.lineno + i, line) for i, line in enumerate(first.value.value.splitlines())]
  return out


def _violations(files, root: str = ROOT) -> list[str]:
  found = []
  for path in files:
    if path == THIS or not path.endswith(TEXT_SUFFIXES + (".py",)):
      continue
    for lineno, line in _prose(path, root):
      for what, rule in RULES.items():
        m = rule.search(line)
        if m:
          found.append(f"{path}:{lineno}: {what} ({m.group(0)!r}): {line.strip()[:120]}")
  return found


def test_docs_comments_and_docstrings_speak_of_the_software():
  files = _tracked_files()
  assert any(f.endswith("README.md") for f in files) and any(f.endswith(".py") for f in files)
  found = _violations(files)
  assert not found, "\n".join(found)


@pytest.mark.parametrize("line, what", [
    ("The recipe of session 18 covers the probes.", "a numbered work period"),
    ("As the fourteenth round showed,", "a numbered work period"),
    ("the goals of issue 13", "an issue number"),
    ("I checked the figures.", "the first person"),
    ("our frame is y-up", "the first person"),
    ("python -m experiments.benchmark official --src=/work/official", "a machine path"),
    ("A /tmp script (not committed) averaged them.", "a machine path"),
    ("see ../shared/DESIGN.md", "a file outside the repository"),
    ("No GPU was lent to this run.", "a remark on which machine was lent"),
])
def test_each_rule_catches_its_example(tmp_path, line, what):
  """The rules are not vacuous: each example is caught, in Markdown and in a Python comment."""
  md, py = tmp_path / "page.md", tmp_path / "mod.py"
  md.write_text(f"# A page\n\n{line}\n")
  py.write_text(f"x = 1  # {line}\ny = 'a value: /tmp/x, I, we'  # I/O is fine\n")
  found = _violations(["page.md", "mod.py"], str(tmp_path))
  assert [f for f in found if f.startswith("page.md:3:") and what in f], found
  assert [f for f in found if f.startswith("mod.py:1:") and what in f], found
  assert not [f for f in found if f.startswith("mod.py:2:")], found


def test_plain_prose_passes():
  text = ("The recipe covers every probe condition in two seeds (2026-12-18, 2-core CPU). "
          "Run `python -m experiments.probe --workdir=runs/unified_tiny`; I/O is host-side; "
          "per round of the benchmark's alternation, the official side runs first.")
  for what, rule in RULES.items():
    assert not rule.search(text), what


def _bash_blocks(markdown: str) -> list[list[str]]:
  return [[l for l in block.strip().splitlines() if l.strip() and not l.startswith("#")]
          for block in re.findall(r"```bash\n(.*?)```", markdown, re.S)]


def test_ci_runs_the_readme_setup_commands_verbatim():
  """.ci/run is what CI runs on a fresh clone: the README's install line, its main job and its
  test command, as written."""
  with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as f:
    blocks = _bash_blocks(f.read())
  with open(os.path.join(ROOT, ".ci", "run"), encoding="utf-8") as f:
    ci = [l.strip() for l in f.read().splitlines()]
  setup, tests = blocks[0], blocks[1]
  assert setup[0].startswith("python3 -m venv .venv") and 'pip install -e ".[dev]"' in setup[0]
  assert [l for l in setup if l.startswith("python -m experiments.")][:1], setup
  for line in setup:
    assert line in ci, line
  assert tests == ['. .venv/bin/activate && python -m pytest -q'] and "python -m pytest -q" in ci


def test_front_pages_stay_short():
  for page, most in (("README.md", 150), (os.path.join("docs", "results.md"), 300)):
    with open(os.path.join(ROOT, page), encoding="utf-8") as f:
      n = len(f.read().splitlines())
    assert n <= most, f"{page}: {n} lines, at most {most}"
