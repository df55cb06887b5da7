"""What the entry points share: config names, one-line flag errors, --help with examples.

Every command-line error of train, sample, evaluate and benchmark is one line on stderr that
names the flag and what was expected, with exit status 2 and no traceback (`fail`,
`flag_error`, `ArgumentParser`). Errors the library raises about an argument start with the
argument's name (`num_samples: expected >= 1, got 0`); `flag_error` maps such a name to the
command's flag. Anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import os
import re
import sys

from absl import flags

CONFIG_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs")
CONFIG_NAMES = ("hoi", "hhi", "hsi", "unified")
SCALES = ("tiny", "small", "paper", "official")
DEFAULT_SCALE = "paper"
# `uniinter_jax.diffusion.SPACINGS`, restated so that --help needs no jax import
# (tests/test_cli.py checks that the two agree)
DDIM_SPACINGS = ("uniform", "quadratic")


def define_spacing_flag(flag_values: flags.FlagValues = flags.FLAGS):
  """The --spacing flag of the sampling CLIs (evaluate, probe, sample)."""
  return flags.DEFINE_enum("spacing", DDIM_SPACINGS[0], list(DDIM_SPACINGS),
                           "DDIM steps: uniform (official) or quadratic (denser at small t)",
                           flag_values=flag_values)


def define_sampler_flags(flag_values: flags.FlagValues = flags.FLAGS):
  """(--num_steps, --eta) of the sampling CLIs: None unless given, then the run's
  config.sampling (`sampler_settings`)."""
  steps = flags.DEFINE_integer("num_steps", None, "DDIM steps (default: the run's config.sampling.num_steps; "
                               "the recipe's 5, the official 100)", flag_values=flag_values)
  eta = flags.DEFINE_float("eta", None, "DDIM eta (default: the run's config.sampling.eta; the recipe's 1, "
                           "the official 0)", flag_values=flag_values)
  return steps, eta


CHUNK_DEFAULT = 8  # generate.DEFAULT_CHUNK (a test checks they agree; no JAX import for --help)


def define_chunk_flag(flag_values: flags.FlagValues = flags.FLAGS):
  """The --chunk flag of evaluate and the probe: at most how many (condition, sample) pairs one
  denoiser call draws (`Generator.chunk`)."""
  return flags.DEFINE_integer("chunk", CHUNK_DEFAULT, "at most this many (condition, sample) pairs per denoiser "
                              "call (the results do not depend on it; on the 2-core CPU calls of 8 are faster "
                              "than of 32, docs/benchmarks.md; an accelerator fills more)", flag_values=flag_values)


def sampler_settings(workdir: str, num_steps: int | None = None, eta: float | None = None) -> tuple[int, float]:
  """(DDIM steps, eta): the values given, else the run's config.sampling. A run trained before
  configs had a sampling section takes its task and scale's current config's."""
  if num_steps is not None and eta is not None:
    return int(num_steps), float(eta)
  from uniinter_jax.generate import load_run_config
  config = load_run_config(workdir)
  sampling = config.get("sampling")
  if sampling is None:
    from experiments.configs import base
    task, scale = str(config.get("task", "unified")), str(config.get("scale", DEFAULT_SCALE))
    if task not in base.TASK_MIX or scale not in base.SCALES:
      raise ValueError(f"--num_steps: {workdir}/config.json has no sampling section and no known task / scale "
                       f"({task!r}, {scale!r}); give --num_steps and --eta")
    sampling = base.get_config(task, scale).sampling
  return (int(sampling.num_steps) if num_steps is None else int(num_steps),
          float(sampling.eta) if eta is None else float(eta))


def one_line(text) -> str:
  """Whitespace (newlines included) collapsed to single spaces."""
  return re.sub(r"\s+", " ", str(text)).strip()


def fail(message) -> int:
  """Prints `message` as one line on stderr; returns the exit status 2."""
  print(one_line(message), file=sys.stderr, flush=True)
  return 2


def write_report(md_path: str, json_path: str, md: str, data) -> None:
  """Writes a command's markdown and JSON (making the directories), then prints the markdown."""
  import json
  for path in (md_path, json_path):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  with open(md_path, "w") as f:
    f.write(md)
  with open(json_path, "w") as f:
    json.dump(data, f, indent=2)
  print(md)


# -- configs: names beside file paths ---------------------------------------------------------

def resolve_config(spec: str) -> tuple[str, str]:
  """`--config`'s value -> (config file path with its scale suffix, display name 'task:scale').

  Accepts a name (hoi | hhi | hsi | unified) with an optional :tiny | :small | :paper (default
  :paper), or a config file path with an optional suffix. ValueError (naming --config) otherwise.
  """
  spec = str(spec).strip()
  path, _, scale = spec.partition(":")
  expected = (f"expected one of {'|'.join(CONFIG_NAMES)} with an optional :{'|:'.join(SCALES)}, "
              f"or a config file such as experiments/configs/hoi.py:tiny")
  if path in CONFIG_NAMES:
    scale = scale or DEFAULT_SCALE
    if scale not in SCALES:
      raise ValueError(f"--config: scale {scale!r} unknown; {expected}; got {spec!r}")
    return os.path.join(CONFIG_DIR, f"{path}.py") + f":{scale}", f"{path}:{scale}"
  if path.endswith(".py") and os.path.isfile(path):
    stem = os.path.splitext(os.path.basename(path))[0]
    if scale and stem in CONFIG_NAMES and scale not in SCALES:
      raise ValueError(f"--config: scale {scale!r} unknown; {expected}; got {spec!r}")
    return spec, f"{stem}:{scale or DEFAULT_SCALE}" if stem in CONFIG_NAMES else spec
  raise ValueError(f"--config: {expected}; got {spec!r}" +
                   ("" if not path.endswith(".py") else f" (no such file: {path})"))


def expand_config_flag(argv: list[str], name: str = "config") -> tuple[list[str], str | None]:
  """argv with `--config=NAME[:scale]` (or `--config NAME`) replaced by the config file path;
  also returns the display name ('hoi:paper'), None when the flag is absent."""
  out, display, i = [], None, 0
  flag = f"--{name}"
  while i < len(argv):
    a = argv[i]
    if a == flag and i + 1 < len(argv):
      path, display = resolve_config(argv[i + 1])
      out += [flag, path]
      i += 2
      continue
    if a.startswith(flag + "="):
      path, display = resolve_config(a[len(flag) + 1:])
      out.append(f"{flag}={path}")
    else:
      out.append(a)
    i += 1
  return out, display


# -- absl flags ---------------------------------------------------------------------------------

def wants_help(argv) -> bool:
  return any(a in ("-h", "--help", "--helpfull", "--helpshort", "-?") for a in argv[1:])


def print_help(doc: str, flag_values: flags.FlagValues) -> int:
  """The entry point's docstring (usage and examples) and its flags, on stdout; returns 0."""
  print(doc.strip())
  print("\nflags:")
  text = flag_values.get_help(include_special_flags=False)
  print("\n".join(l for l in text.splitlines() if l.startswith(" ")))  # without the module headers
  return 0


def help_or_parse(doc: str, flag_values: flags.FlagValues, argv: list[str]) -> int | None:
  """An entry point's start: prints the help (returns 0) or parses argv into `flag_values`
  (returns None, or the exit status 2 after the one-line error)."""
  if wants_help(argv):
    return print_help(doc, flag_values)
  err = parse_flags(flag_values, argv)
  return fail(err) if err else None


def parse_flags(flag_values: flags.FlagValues, argv: list[str]) -> str | None:
  """Parses argv into `flag_values`; returns None, or the one-line error."""
  flag_values.unparse_flags()
  try:
    flag_values(argv)
  except flags.Error as e:
    msg = one_line(e)
    m = re.match(r"flag --([\w.]+)=(.*?): (.*)$", msg)
    if m:  # absl: "flag --num_samples=abc: could not convert ..." -> name the flag first
      msg = f"--{m.group(1)}: {m.group(3)} (got {m.group(2)!r})"
    elif msg.startswith("Unknown command line flag"):
      msg = f"{msg}; see --help"
    return msg
  return None


def flag_error(exc: BaseException, flag_names, prefix: str = "--") -> str | None:
  """A one-line `--flag: ...` message when `exc` is about one of `flag_names`, else None.

  The library names the argument first (`num_samples: expected >= 1, got 0`); the entry
  points raise with the flag already (`--formats: ...`). `prefix`: what makes the name a flag
  ("--config." for the config fields train names, `train.batch_size = 3 must be ...`).
  """
  msg = one_line(exc)
  if msg.startswith("--"):
    return msg
  m = re.match(r"([A-Za-z_][\w.]*)\s*[:=]", msg)
  if m and m.group(1).split(".")[0] in set(flag_names):
    return f"{prefix}{msg}"
  return None


# -- argparse (the benchmark suites) ----------------------------------------------------------

def positive_int(text: str) -> int:
  """argparse type: an integer >= 1."""
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
  if v < 1:
    raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
  return v


def scale_list(text: str) -> str:
  """argparse type: comma-separated config scales (tiny,small,paper)."""
  names = [t.strip() for t in str(text).split(",")]
  bad = [n for n in names if n not in SCALES]
  if bad or not names:
    raise argparse.ArgumentTypeError(f"expected comma-separated scales of {'|'.join(SCALES)}, got {text!r}")
  return ",".join(names)


class ArgumentParser(argparse.ArgumentParser):
  """argparse with one-line errors (exit 2, no usage block) and the description and epilog
  (examples) shown verbatim by --help."""

  def __init__(self, *args, **kwargs):
    kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
    super().__init__(*args, **kwargs)

  def error(self, message):
    # argparse: "argument --steps: invalid int value: 'x'" -> "--steps: invalid int value: 'x'"
    message = re.sub(r"^argument ([^:]+): ", r"\1: ", one_line(message))
    self.exit(2, f"{self.prog}: {message}; see --help\n")
