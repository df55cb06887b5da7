"""The paper's ablation table from evaluated runs: `python -m experiments.ablate --runs=...`.

Gathers the evaluate outputs (`RUN/eval/eval_step<step>.json`, written by
`python -m experiments.evaluate --workdir=RUN`) of several training runs into the layout of
Uni-Inter's ablation tables: per task protocol one table, one row per setting ("w/o unified":
one model per task against the unified model; "w/o space dist.": the regression
representation against the heatmap), the columns the protocol's metrics as evaluate prints
them. Nothing is sampled: every figure is read from the evaluate JSONs.

--runs is a comma-separated list of settings, `LABEL=RUN[+RUN...]`:
  LABEL=RUN             a setting of one run, scored on every task it was evaluated on;
  LABEL=RUN1+RUN2+...   a setting of one run per task (the "w/o unified" models): each task's
                        figures come from the run that trained on it (its config.json's
                        data.tasks), and two runs of one setting may not share a task;
  LABEL=...,RUN         an item without `LABEL=`, or a LABEL given again, is one more seed of
                        that setting: the row shows the mean over its seeds and each seed's
                        value, `6.18 (6.05 / 6.31)`.
RUN is a run directory, optionally `@STEP` (the evaluation of checkpoint STEP; default
--step, else the newest eval_step*.json in RUN/eval), or the path of an evaluate JSON itself.

The ground-truth and mean-motion rows come from the first run evaluated on each task. Every
run must have been evaluated with the same settings (split, num_sequences, windows,
num_samples, repetitions, num_steps, eta, spacing, guidance, seed) on the same test windows;
otherwise the command stops and names the field. A row is marked `(resumed)` when one of its
runs continued from a checkpoint: the trainer writes every resume to RUN/resumes.jsonl. For
runs trained before it did, metrics.jsonl shows a resume only when a step is logged twice (a
resume from a checkpoint older than the last log); name other such settings with --resumed.

Writes `ablation.md` and `ablation.json` (every figure of every seed) into --out (a directory,
or a .md path whose .json goes beside it; default: the first run's eval directory) and prints
the markdown.

Examples:
  python -m experiments.ablate --runs=unified=runs/unified_tiny,per_task=runs/hoi_tiny+runs/hhi_tiny+runs/hsi_tiny
  python -m experiments.ablate --runs=unified=runs/unified_tiny,runs/unified_tiny_s1,regression=runs/unified_tiny_regression
  python -m experiments.ablate --runs=unified=runs/unified_tiny@2400,regression=runs/unified_tiny_regression@2400 --out=docs/ablation.md
  python -m experiments.ablate --runs=unified=runs/unified_tiny,regression=runs/unified_tiny_regression --resumed=regression
"""
from __future__ import annotations

import dataclasses
import glob
import json
import math
import os
import re
import sys

from absl import flags

from experiments import _cli

# A private FlagValues, as in evaluate: tests call `main` directly.
FLAGS = flags.FlagValues()

_RUNS = flags.DEFINE_string("runs", None, "the settings, LABEL=RUN[+RUN...] comma-separated; an item without "
                            "LABEL= or a repeated LABEL is another seed of that setting (see above; required)",
                            flag_values=FLAGS)
_STEP = flags.DEFINE_integer("step", None, "read every run's eval_step<STEP>.json (default: each run's newest; "
                             "RUN@STEP overrides it for one run)", flag_values=FLAGS)
_RESUMED = flags.DEFINE_list("resumed", [], "labels of settings whose runs resumed from a checkpoint, "
                             "comma-separated (marked in the table)", flag_values=FLAGS)
_OUT = flags.DEFINE_string("out", None, "output directory, or a .md file (default: the first run's eval "
                           "directory)", flag_values=FLAGS)

RUNS_FORM = ("expected LABEL=RUN[+RUN...] items, comma-separated (RUN: a run directory, optionally @STEP, "
             "or an eval JSON; an item without LABEL= is another seed of the setting before it), e.g. "
             "unified=runs/unified_tiny,runs/unified_tiny_s1,per_task=runs/hoi_tiny+runs/hhi_tiny+runs/hsi_tiny")
LABEL = re.compile(r"^[A-Za-z0-9_.-]+$")
EVAL_NAME = re.compile(r"^eval_step(\d+)\.json$")
# result['settings'] fields that make two evaluations comparable (each an evaluate flag of the
# same name); `chunk` only batches the sampler
COMPARED = ("split", "num_sequences", "windows", "num_samples", "repetitions", "num_steps", "eta", "spacing",
            "guidance", "seed")
GT, MEAN = "ground truth", "mean motion"  # report.GT, report.MEAN (checked by the tests)
DEFAULT_SEQUENCES = "2 per task, 16 for HHI"  # report.DEFAULT_SEQUENCES (checked by the tests)
TASK_ORDER = ("hoi", "hhi", "hsi", "compound")


class AblateError(ValueError):
  """A usage error: one line that starts with the flag it is about."""


@dataclasses.dataclass
class RunSpec:
  path: str  # as given: a run directory or an eval JSON
  step: int | None = None  # @STEP


@dataclasses.dataclass
class Setting:
  label: str
  seeds: list  # list[list[RunSpec]]: per seed, the runs (one, or one per task)


# -- --runs -------------------------------------------------------------------------------------

def parse_runs(text) -> list[Setting]:
  """`--runs`'s value -> the settings in order of first appearance (AblateError naming --runs)."""
  raw = "" if text is None else str(text)

  def bad(why):
    return AblateError(f"--runs: {RUNS_FORM}; {why}; got {raw!r}")

  if not raw.strip():
    raise bad("it is empty")
  settings: dict[str, Setting] = {}
  last = None
  for item in raw.split(","):
    item = item.strip()
    if not item:
      raise bad("an empty item (two commas, or a comma at an end)")
    label, eq, group = item.partition("=")
    if not eq:
      if last is None:
        raise bad(f"the first item {item!r} has no LABEL=")
      label, group = last, item
    else:
      label = label.strip()
      if not LABEL.match(label):
        raise bad(f"label {label!r} is not made of letters, digits, '_', '.', '-'")
    runs = []
    for part in group.split("+"):
      part = part.strip()
      if not part:
        raise bad(f"an empty RUN in {item!r}")
      path, at, step = part.rpartition("@")
      if at and re.fullmatch(r"\d+", step) and path:
        runs.append(RunSpec(path, int(step)))
      else:
        runs.append(RunSpec(part))
    settings.setdefault(label, Setting(label, [])).seeds.append(runs)
    last = label
  seen = {}
  for s in settings.values():
    for i, seed in enumerate(s.seeds):
      for r in seed:
        key = os.path.normpath(os.path.abspath(r.path))
        if key in seen:
          raise bad(f"{r.path} is given twice ({seen[key]} and {s.label} seed {i + 1})")
        seen[key] = f"{s.label} seed {i + 1}"
  return list(settings.values())


# -- reading the runs ----------------------------------------------------------------------------

@dataclasses.dataclass
class Evaluated:
  """One run's evaluate output."""
  spec: RunSpec
  setting: str
  run_dir: str
  json_path: str
  result: dict
  trained: list  # tasks it trained on
  training_seed: int | None
  resumed: str | None  # why it counts as resumed, or None

  @property
  def own(self) -> dict:
    return self.result["runs"][0]

  def where(self) -> str:
    return f"{self.setting} ({self.spec.path})"


def _eval_steps(eval_dir: str) -> dict:
  out = {}
  for p in glob.glob(os.path.join(glob.escape(eval_dir), "eval_step*.json")):
    m = EVAL_NAME.match(os.path.basename(p))
    if m:
      out[int(m.group(1))] = p
  return out


def _locate(spec: RunSpec, default_step: int | None):
  """(run directory, eval JSON path or None, what was expected)."""
  if spec.path.endswith(".json"):
    if not os.path.isfile(spec.path):
      return None, None, spec.path
    parent = os.path.dirname(os.path.abspath(spec.path))
    run_dir = os.path.dirname(parent) if os.path.basename(parent) == "eval" else parent
    return run_dir, spec.path, spec.path
  if not os.path.isdir(spec.path):
    raise AblateError(f"--runs: {spec.path!r} is not a run directory (no such directory)")
  eval_dir = os.path.join(spec.path, "eval")
  step = spec.step if spec.step is not None else default_step
  found = _eval_steps(eval_dir)
  if step is not None:
    p = os.path.join(eval_dir, f"eval_step{step}.json")
    there = f" (evaluated there: step {', '.join(str(k) for k in sorted(found))})" if found else ""
    return spec.path, (p if os.path.isfile(p) else None), p + there
  if not found:
    return spec.path, None, os.path.join(eval_dir, "eval_step*.json")
  return spec.path, found[max(found)], None


def _trained_tasks(run_dir: str, result: dict) -> list:
  """The tasks the run trained on: config.json's data.tasks (and compound with
  data.include_compound); without a config.json, the tasks it was evaluated on."""
  path = os.path.join(run_dir, "config.json")
  try:
    with open(path) as f:
      data = json.load(f).get("data", {})
    tasks = list(data.get("tasks", []))
    if data.get("include_compound"):
      tasks.append("compound")
    return tasks
  except (OSError, ValueError, AttributeError):
    return list(result.get("tasks", {}))


def _training_seed(run_dir: str):
  try:
    with open(os.path.join(run_dir, "config.json")) as f:
      return json.load(f).get("seed")
  except (OSError, ValueError, AttributeError):
    return None


def resume_evidence(run_dir: str) -> str | None:
  """Why the run counts as resumed, else None: the trainer's resumes.jsonl (every resume of a
  run trained by this version), or metrics.jsonl logging a step again or going back (a resume
  from a checkpoint older than the last log, in runs trained before the trainer kept that file)."""
  from uniinter_jax.train import logging as log_lib
  try:
    resumes = log_lib.read_resumes(run_dir)
  except (OSError, ValueError) as e:
    raise AblateError(f"--runs: {os.path.join(run_dir, log_lib.RESUMES_FILE)} is not JSON lines ({e})") from e
  if resumes:
    return f"{log_lib.RESUMES_FILE}: resumed at step " + ", ".join(str(r.get("step")) for r in resumes)
  path = os.path.join(run_dir, "metrics.jsonl")
  if not os.path.isfile(path):
    return None
  prev = None
  with open(path) as f:
    for line in f:
      try:
        step = int(json.loads(line)["step"])
      except (ValueError, KeyError, TypeError):
        continue
      if prev is not None and step <= prev:
        return f"metrics.jsonl logs step {step} after step {prev}"
      prev = step
  return None


def _evaluate_command(run_dir: str, step, settings: dict | None) -> str:
  """The evaluate command that writes the missing JSON, with the reference's settings."""
  from experiments import evaluate
  cmd = f"python -m experiments.evaluate --workdir={run_dir}"
  if step is not None:
    cmd += f" --step={step}"
  for k in COMPARED if settings else ():
    if k in settings and k in evaluate.FLAGS and settings[k] != evaluate.FLAGS[k].default:
      cmd += f" --{k}={settings[k]}"
  return cmd


def load(settings: list[Setting], default_step: int | None = None) -> list[list[list[Evaluated]]]:
  """Every run's evaluate JSON, per setting and seed (AblateError naming --runs when one is
  missing, with the path expected and the command that writes it)."""
  out, missing = [], []
  for s in settings:
    seeds = []
    for seed in s.seeds:
      runs = []
      for spec in seed:
        run_dir, path, expected = _locate(spec, default_step)
        if path is None:
          missing.append((s.label, spec, run_dir, expected))
          continue
        with open(path) as f:
          result = json.load(f)
        if not isinstance(result, dict) or not result.get("runs") or "tasks" not in result:
          raise AblateError(f"--runs: {s.label}: {path} is not an evaluate output (no 'runs' / 'tasks')")
        runs.append(Evaluated(spec, s.label, run_dir, path, result, _trained_tasks(run_dir, result),
                              _training_seed(run_dir), resume_evidence(run_dir)))
      seeds.append(runs)
    out.append(seeds)
  if missing:
    label, spec, run_dir, expected = missing[0]
    ref = next((r.result.get("settings") for seeds in out for runs in seeds for r in runs), None)
    if run_dir is None:
      raise AblateError(f"--runs: {label}: no evaluate output at {expected} (no such file)")
    step = spec.step if spec.step is not None else default_step
    raise AblateError(f"--runs: {label}: no evaluation of {run_dir}: expected {expected}; write it with "
                      f"{_evaluate_command(run_dir, step, ref)}"
                      + (f" ({len(missing) - 1} more run(s) lack one)" if len(missing) > 1 else ""))
  return out


# -- checks ---------------------------------------------------------------------------------------

def check_comparable(loaded) -> None:
  """The same evaluate settings, test windows and motion evaluator in every run."""
  flat = [r for seeds in loaded for runs in seeds for r in runs]
  ref = flat[0]
  rs = ref.result.get("settings", {})
  for r in flat[1:]:
    s = r.result.get("settings", {})
    for k in COMPARED:
      if rs.get(k) != s.get(k):
        raise AblateError(
            f"--runs: {r.where()} was evaluated with {k} = {s.get(k)!r} and {ref.where()} with {k} = "
            f"{rs.get(k)!r} ({r.json_path} against {ref.json_path}); the rows compare only under the same "
            f"evaluate settings: re-evaluate one of them with --{k}={rs.get(k)}")
  windows, evaluator = {}, None
  for r in flat:
    for task, entry in r.result["tasks"].items():
      key = (entry.get("sequences"), entry.get("windows"), tuple(entry.get("names") or ()))
      if task not in windows:
        windows[task] = (key, r)
      elif windows[task][0] != key:
        first = windows[task][1]
        raise AblateError(
            f"--runs: {r.where()} was evaluated on other {task} test windows than {first.where()} "
            f"({key[0]} sequences, {key[1]} windows against {windows[task][0][0]}, {windows[task][0][1]}); "
            f"its data differ (the data source, data.synthetic_sequences, T), so its rows do not compare")
    ev = r.result.get("evaluator")
    if "hhi" in r.result["tasks"] and ev:
      if evaluator is None:
        evaluator = (ev.get("config"), r)
      elif evaluator[0] != ev.get("config"):
        raise AblateError(f"--runs: {r.where()}'s HHI motion evaluator ({ev.get('path')}) has another config than "
                          f"{evaluator[1].where()}'s; FID / Diversity / MultiModality compare only under one "
                          f"evaluator (evaluate --evaluator_dir)")


def _sources(setting: str, runs: list[Evaluated]) -> dict:
  """task -> the run whose figures the seed shows for it."""
  if len(runs) == 1:
    return {t: runs[0] for t in runs[0].result["tasks"]}
  out = {}
  for task in {t for r in runs for t in r.result["tasks"]}:
    cands = [r for r in runs if task in r.trained and task in r.result["tasks"]]
    if len(cands) > 1:
      raise AblateError(f"--runs: {setting}: {cands[0].spec.path} and {cands[1].spec.path} both trained on {task}; "
                        f"a setting of several runs takes one run per task (seeds: separate items)")
    if cands:
      out[task] = cands[0]
  for r in runs:
    if r not in out.values():
      raise AblateError(f"--runs: {setting}: {r.spec.path} trained on {', '.join(r.trained) or 'no task'} and "
                        f"contributes none of the tasks it was evaluated on ({', '.join(r.result['tasks'])})")
  return out


# -- the table -------------------------------------------------------------------------------------

def _figures(row: dict) -> dict:
  return {k: float(v) for k, v in row.items()
          if not k.endswith("_ci") and isinstance(v, (int, float)) and not isinstance(v, bool)}


def _fmt(value, digits: int) -> str:
  return "-" if value is None else f"{value:.{digits}f}"


def _cell(entry: dict | None, key: str, digits: int) -> str:
  """One setting's cell: evaluate's `value +- ci` for one seed, `mean (v1 / v2 / ...)` for several."""
  if entry is None or key not in entry["figures"]:
    return "-"
  fig = entry["figures"][key]
  if len(fig["values"]) == 1:
    s = _fmt(fig["mean"], digits)
    ci = fig["ci"][0]
    if ci is not None and ci > 0:
      s += f" +- {ci:.{digits}f}"
    return s
  return f"{_fmt(fig['mean'], digits)} ({' / '.join(_fmt(v, digits) for v in fig['values'])})"


def _seed_figures(rows: list) -> dict:
  """Per metric: mean over the seeds that have it, each seed's value (None where a seed has
  no such figure) and CI."""
  keys = []
  for row in rows:
    for k in _figures(row or {}):
      if k not in keys:
        keys.append(k)
  out = {}
  for k in keys:
    values = [None if row is None or k not in row else float(row[k]) for row in rows]
    cis = [None if row is None or f"{k}_ci" not in row else float(row[f"{k}_ci"]) for row in rows]
    present = [v for v in values if v is not None and math.isfinite(v)]
    out[k] = {"mean": sum(present) / len(present) if present else None, "values": values, "ci": cis}
  return out


def build(settings: list[Setting], loaded, resumed_labels=()) -> dict:
  """The ablation as a JSON-able dict: the settings (their runs, steps, seeds and resume
  evidence), the evaluate settings, and per task protocol the rows."""
  unknown = [l for l in resumed_labels if l not in [s.label for s in settings]]
  if unknown:
    raise AblateError(f"--resumed: expected labels of --runs ({', '.join(s.label for s in settings)}), "
                      f"got {unknown[0]!r}")
  from uniinter_jax.eval import report
  check_comparable(loaded)
  flat = [r for seeds in loaded for runs in seeds for r in runs]
  sources = [[_sources(s.label, runs) for runs in seeds] for s, seeds in zip(settings, loaded)]
  tasks = [t for t in TASK_ORDER if any(t in r.result["tasks"] for r in flat)]
  tasks += sorted({t for r in flat for t in r.result["tasks"]} - set(tasks))

  out_settings = []
  for s, seeds, srcs in zip(settings, loaded, sources):
    seed_info = []
    for runs, src in zip(seeds, srcs):
      seed_info.append({"runs": [{
          "path": r.spec.path, "eval_json": r.json_path, "label": r.own.get("label"), "step": r.own.get("step"),
          "representation": r.own.get("representation"), "parameters": r.own.get("parameters"),
          "training_seed": r.training_seed, "trained_on": r.trained,
          "tasks": sorted((t for t, x in src.items() if x is r), key=tasks.index),
          "resumed": r.resumed} for r in runs]})
    evidence = [x["resumed"] for si in seed_info for x in si["runs"] if x["resumed"]]
    marked = s.label in resumed_labels
    out_settings.append({"label": s.label, "seeds": seed_info, "resumed": bool(evidence or marked),
                         "resumed_by": (["--resumed"] if marked else []) + evidence})

  out_tasks = {}
  for task in tasks:
    ref = next(r for r in flat if task in r.result["tasks"])
    ref_entry = ref.result["tasks"][task]
    entry = {"sequences": ref_entry.get("sequences"), "windows": ref_entry.get("windows"),
             "samples_per_window": ref_entry.get("samples_per_window"), "reference": ref.json_path,
             "protocols": {}}
    for p, block in ref_entry["protocols"].items():
      rows = {}
      for label in (GT, MEAN):
        if label in block["rows"]:
          rows[label] = {"kind": "reference", "figures": _seed_figures([block["rows"][label]])}
      for s, srcs, info in zip(settings, sources, out_settings):
        per_seed = []
        for src in srcs:
          r = src.get(task)
          prow = None
          if r is not None:
            pblock = r.result["tasks"][task]["protocols"].get(p, {"rows": {}})
            own = r.own.get("label")
            if own not in pblock["rows"]:
              raise AblateError(f"--runs: {r.where()}: {r.json_path} has no row {own!r} in its {task} / {p} table")
            prow = pblock["rows"][own]
          per_seed.append(prow)
        rows[s.label] = {"kind": "setting", "resumed": info["resumed"],
                         "figures": _seed_figures(per_seed) if any(x is not None for x in per_seed) else {}}
      entry["protocols"][p] = {
          "title": report.PROTOCOL_TITLES.get(p, p).format(S=ref_entry.get("samples_per_window")),
          "columns": [list(c) for c in report.COLUMNS.get(p, [])], "rows": rows}
    out_tasks[task] = entry
  return {"settings": out_settings, "evaluate_settings": flat[0].result.get("settings", {}),
          "tasks": out_tasks}


def _describe_run(x: dict) -> str:
  bits = [x["representation"] or "?", f"step {x['step']}"]
  if x["training_seed"] is not None:
    bits.append(f"training seed {x['training_seed']}")
  if x["resumed"]:
    bits.append(f"resumed: {x['resumed']}")
  return f"{x['path']} ({', '.join(bits)})"


def markdown(table: dict) -> str:
  """The ablation as markdown: the settings and their runs, then one table per protocol."""
  s = table["evaluate_settings"]
  lines = ["# Ablations", ""]
  for st in table["settings"]:
    seeds = []
    for si in st["seeds"]:
      runs = si["runs"]
      if len(runs) == 1:
        text = _describe_run(runs[0])
      else:
        text = "; ".join(f"{'+'.join(x['tasks']) or 'no task'} from {_describe_run(x)}" for x in runs)
      seeds.append(text)
    mark = "" if len(seeds) == 1 else f", {len(seeds)} seeds"
    if st["resumed"]:
      mark += " (resumed" + (", marked by --resumed" if "--resumed" in st["resumed_by"] else "") + ")"
    lines.append(f"- `{st['label']}`{mark}: " + "; ".join(seeds))
  g = "none" if s.get("guidance") is None else s.get("guidance")
  n = s.get("num_sequences")
  seqs = ("every sequence per task" if n == 0 else f"evaluate's default sequences ({DEFAULT_SEQUENCES})"
          if n is None else f"{n} sequences per task")
  lines.append(f"- evaluated on split `{s.get('split')}`, {seqs} ({s.get('windows')} windows), "
               f"{s.get('num_samples')} HOI samples, {s.get('repetitions')} repetitions, "
               f"DDIM {s.get('num_steps')} steps ({s.get('spacing', 'uniform')}), eta {s.get('eta')}, "
               f"guidance {g}, seed {s.get('seed')}")
  lines.append("- a setting of several seeds shows their mean, then each seed's value in brackets; "
               "a setting of one seed shows evaluate's figure (+- its 95 % interval)")
  for task, entry in table["tasks"].items():
    for p, block in entry["protocols"].items():
      cols = [tuple(c) for c in block["columns"]]
      if not cols:  # a protocol report.COLUMNS does not know: every figure of its rows
        keys = []
        for row in block["rows"].values():
          keys += [k for k in row["figures"] if k not in keys]
        cols = [(k, k, 3) for k in keys]
      lines += ["", f"## {block['title']}", "",
                f"{entry['sequences']} {s.get('split')} sequences, {entry['windows']} windows, "
                f"{entry['samples_per_window']} samples per window; ground truth and mean motion from "
                f"{entry['reference']}.", ""]
      lines.append("| setting | " + " | ".join(c[1] for c in cols) + " |")
      lines.append("|---|" + "---|" * len(cols))
      for label, row in block["rows"].items():
        name = label + (" (resumed)" if row.get("resumed") else "")
        lines.append(f"| {name} | " + " | ".join(_cell(row, k, d) for k, _, d in cols) + " |")
  return "\n".join(lines) + "\n"


def _outputs(out: str | None, loaded) -> tuple[str, str]:
  if out and out.endswith(".md"):
    return out, out[:-3] + ".json"
  if not out:
    first = loaded[0][0][0]
    out = os.path.dirname(os.path.abspath(first.json_path))
  return os.path.join(out, "ablation.md"), os.path.join(out, "ablation.json")


def main(argv=None) -> int:
  argv = list(sys.argv if argv is None else argv)
  status = _cli.help_or_parse(__doc__, FLAGS, argv)
  if status is not None:
    return status
  if _RUNS.value is None:
    return _cli.fail(f"--runs: required: {RUNS_FORM}")
  try:
    settings = parse_runs(_RUNS.value)
    loaded = load(settings, _STEP.value)
    table = build(settings, loaded, [l.strip() for l in _RESUMED.value if l.strip()])
  except AblateError as e:
    return _cli.fail(e)
  md_path, json_path = _outputs(_OUT.value, loaded)
  _cli.write_report(md_path, json_path, markdown(table), table)
  print(f"wrote {md_path} and {json_path}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
