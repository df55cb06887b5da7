"""experiments.ablate: the ablation table gathered from evaluate JSONs written here (no model)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from experiments import ablate
from uniinter_jax.train import logging as log_lib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SETTINGS = {"split": "test", "num_sequences": None, "windows": "sliding", "num_samples": 20, "repetitions": 3,
            "num_steps": 10, "eta": 0.0, "spacing": "uniform", "guidance": None, "seed": 0, "chunk": 32}
PROTOCOLS = {"hoi": ("omomo", "chois"), "hhi": ("regennet",), "hsi": ("trumans",)}
METRIC = {"omomo": "mpjpe_cm", "chois": "mpjpe_cm", "regennet": "fid", "trumans": "goal_dist_cm"}


def _row(protocol: str, value: float, ci: float = 0.0) -> dict:
  """A row of `protocol` whose every metric is `value` (its key metric exactly `value`)."""
  keys = {"omomo": ["mpjpe_cm", "troot_cm", "foot_sliding", "contact_precision", "contact_recall",
                    "contact_accuracy", "contact_f1"],
          "regennet": ["fid", "diversity", "multimodality"],
          "trumans": ["goal_dist_cm", "foot_sliding", "mpjpe_cm", "troot_cm"]}[
              "omomo" if protocol == "chois" else protocol]
  row = {k: value for k in keys}
  if protocol != "omomo":
    row.update({f"{k}_ci": ci for k in keys})
  return row


def make_run(root, name, figures, *, trained=None, step=4800, settings=None, gt=0.0, seed=0, baseline=None,
             metrics_steps=None):
  """A run directory with config.json and eval/eval_step<step>.json in evaluate's layout.

  figures: {task: value} (the run's own row: every metric = value, CI 0.01); the ground truth
  row's metrics are `gt`, the mean motion's 10 + gt; `baseline`: a further row (as
  --baseline_workdir adds) whose metrics are that value."""
  d = os.path.join(str(root), name)
  os.makedirs(os.path.join(d, "eval"), exist_ok=True)
  with open(os.path.join(d, "config.json"), "w") as f:
    json.dump({"seed": seed, "data": {"tasks": list(trained or figures)}}, f)
  if metrics_steps is not None:
    with open(os.path.join(d, "metrics.jsonl"), "w") as f:
      f.writelines(json.dumps({"step": s, "loss": 0.1}) + "\n" for s in metrics_steps)
  label = f"{name} (heatmap, step {step})"
  runs = [{"label": label, "workdir": d, "step": step, "ema": True, "representation": "heatmap",
           "parameters": 1000, "text_encoder": "hash"}]
  if baseline is not None:
    runs.append(dict(runs[0], label=f"other (regression, step {step})", representation="regression"))
  tasks = {}
  for task, value in figures.items():
    protos = {}
    for p in PROTOCOLS[task]:
      rows = {"ground truth": _row(p, gt), "mean motion": _row(p, 10.0 + gt), label: _row(p, value, 0.01)}
      if baseline is not None:
        rows[runs[1]["label"]] = _row(p, baseline, 0.01)
      protos[p] = {"rows": rows, "wall_s": {k: 1.0 for k in rows}}
    tasks[task] = {"sequences": 2, "windows": 8, "samples_per_window": 20 if task == "hoi" else 3,
                   "names": [f"{task}_{i}@0" for i in range(8)], "protocols": protos}
  result = {"runs": runs, "settings": dict(SETTINGS, **(settings or {})),
            "evaluator": {"path": "evaluators/T16", "config": {"width": 64}, "report": {}} if "hhi" in figures
            else None, "tasks": tasks}
  with open(os.path.join(d, "eval", f"eval_step{step}.json"), "w") as f:
    json.dump(result, f)
  return d


def run_main(*args):
  return ablate.main(["ablate", *args])


def one_line_error(capsys, *args) -> str:
  status = run_main(*args)
  err = capsys.readouterr().err
  assert status == 2, err
  lines = err.strip().splitlines()
  assert len(lines) == 1, err
  return lines[0]


def table_row(md: str, title_start: str, label: str) -> list[str]:
  """The cells of row `label` in the table under the heading that starts with `title_start`."""
  section = md.split(f"## {title_start}", 1)[1].split("\n## ", 1)[0]
  for line in section.splitlines():
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if cells[0] == label:
      return cells[1:]
  raise AssertionError(f"no row {label!r} under {title_start!r}:\n{section}")


def test_per_task_setting_takes_each_task_from_the_run_trained_on_it(tmp_path, capsys):
  uni = make_run(tmp_path, "uni", {"hoi": 6.0, "hhi": 200.0, "hsi": 20.0}, baseline=99.0)
  # the HOI run was also evaluated (zero-shot) on hhi: the per-task row must not take that
  hoi = make_run(tmp_path, "hoi", {"hoi": 7.0, "hhi": 555.0}, trained=["hoi"], baseline=98.0)
  hhi = make_run(tmp_path, "hhi", {"hhi": 150.0})
  hsi = make_run(tmp_path, "hsi", {"hsi": 30.0})
  out = tmp_path / "out"
  assert run_main(f"--runs=unified={uni},per_task={hoi}+{hhi}+{hsi}", f"--out={out}") == 0
  capsys.readouterr()
  table = json.loads((out / "ablation.json").read_text())
  rows = lambda task, p: table["tasks"][task]["protocols"][p]["rows"]  # noqa: E731
  assert rows("hoi", "omomo")["per_task"]["figures"]["mpjpe_cm"]["values"] == [7.0]
  assert rows("hhi", "regennet")["per_task"]["figures"]["fid"]["values"] == [150.0]
  assert rows("hsi", "trumans")["per_task"]["figures"]["goal_dist_cm"]["values"] == [30.0]
  # the run's own row, not the --baseline_workdir row in its JSON
  assert rows("hoi", "omomo")["unified"]["figures"]["mpjpe_cm"]["values"] == [6.0]
  assert rows("hhi", "regennet")["unified"]["figures"]["fid"]["values"] == [200.0]
  md = (out / "ablation.md").read_text()
  assert table_row(md, "HHI", "per_task")[0] == "150.000 +- 0.010"
  assert table_row(md, "HOI, CHOIS", "per_task")[0] == "7.00 +- 0.01"
  assert table_row(md, "HOI, OMOMO", "unified")[0] == "6.00"  # OMOMO rows have no CI
  seeds = table["settings"][1]["seeds"][0]["runs"]
  assert [(os.path.basename(r["path"]), r["tasks"]) for r in seeds] == [("hoi", ["hoi"]), ("hhi", ["hhi"]),
                                                                        ("hsi", ["hsi"])]


def test_two_runs_of_one_setting_may_not_share_a_task(tmp_path, capsys):
  a = make_run(tmp_path, "a", {"hoi": 6.0})
  b = make_run(tmp_path, "b", {"hoi": 7.0})
  line = one_line_error(capsys, f"--runs=per_task={a}+{b}", f"--out={tmp_path}")
  assert line.startswith("--runs: per_task:") and "both trained on hoi" in line


def test_seeds_show_their_mean_and_each_value(tmp_path, capsys):
  s0 = make_run(tmp_path, "s0", {"hoi": 6.05, "hsi": 20.0}, seed=0)
  s1 = make_run(tmp_path, "s1", {"hoi": 6.31, "hsi": 24.0}, seed=1)
  reg = make_run(tmp_path, "reg", {"hoi": 7.5, "hsi": 9.0})
  reg2 = make_run(tmp_path, "reg2", {"hoi": 7.7, "hsi": 11.0}, seed=1)
  out = tmp_path / "out"
  # an item without LABEL= and a repeated label both add a seed
  assert run_main(f"--runs=unified={s0},{s1},regression={reg},regression={reg2}", f"--out={out}") == 0
  capsys.readouterr()
  table = json.loads((out / "ablation.json").read_text())
  fig = table["tasks"]["hoi"]["protocols"]["omomo"]["rows"]["unified"]["figures"]["mpjpe_cm"]
  assert fig["values"] == [6.05, 6.31] and fig["mean"] == pytest.approx(6.18)
  assert [len(s["seeds"]) for s in table["settings"]] == [2, 2]
  md = (out / "ablation.md").read_text()
  assert table_row(md, "HOI, OMOMO", "unified")[0] == "6.18 (6.05 / 6.31)"
  assert table_row(md, "HOI, OMOMO", "regression")[0] == "7.60 (7.50 / 7.70)"
  assert table_row(md, "HSI", "unified")[0] == "22.00 (20.00 / 24.00)"
  assert table_row(md, "HSI", "regression")[0] == "10.00 (9.00 / 11.00)"
  # the header names the seed count and each run with its own training seed
  head = next(line for line in md.splitlines() if line.startswith("- `unified`"))
  assert head.startswith("- `unified`, 2 seeds: ") and "training seed 0" in head and "training seed 1" in head
  assert "- evaluated on split `test`, evaluate's default sequences (2 per task, 16 for HHI) (sliding" in md


def test_reference_rows_come_from_the_first_run_with_the_task(tmp_path, capsys):
  hoi = make_run(tmp_path, "hoi", {"hoi": 7.0}, gt=1.0)
  uni = make_run(tmp_path, "uni", {"hoi": 6.0, "hsi": 20.0}, gt=2.0)
  hsi = make_run(tmp_path, "hsi", {"hsi": 30.0}, gt=3.0)
  out = tmp_path / "out"
  assert run_main(f"--runs=per_task={hoi}+{hsi},unified={uni}", f"--out={out}") == 0
  capsys.readouterr()
  md = (out / "ablation.md").read_text()
  assert table_row(md, "HOI, OMOMO", "ground truth") == ["1.00", "1.00", "1.000", "1.000", "1.000", "1.000", "1.000"]
  assert table_row(md, "HOI, OMOMO", "mean motion")[0] == "11.00"
  # hsi: the first run (hoi) was not evaluated on it; the next run in --runs order (hsi) was
  assert table_row(md, "HSI", "ground truth")[0] == "3.00"
  assert table_row(md, "HSI", "mean motion")[0] == "13.00"
  rows = list(json.loads((out / "ablation.json").read_text())["tasks"]["hoi"]["protocols"]["omomo"]["rows"])
  assert rows == ["ground truth", "mean motion", "per_task", "unified"]


def test_default_output_is_the_first_runs_eval_dir(tmp_path, capsys):
  uni = make_run(tmp_path, "uni", {"hoi": 6.0})
  assert run_main(f"--runs=unified={uni}") == 0
  printed = capsys.readouterr().out
  written = open(os.path.join(uni, "eval", "ablation.md")).read()
  assert written in printed and os.path.isfile(os.path.join(uni, "eval", "ablation.json"))


@pytest.mark.parametrize("field, value", [("num_steps", 100), ("seed", 1), ("num_sequences", 0)])
def test_runs_evaluated_differently_are_refused(tmp_path, capsys, field, value):
  a = make_run(tmp_path, "a", {"hoi": 6.0})
  b = make_run(tmp_path, "b", {"hoi": 7.0}, settings={field: value})
  line = one_line_error(capsys, f"--runs=unified={a},regression={b}", f"--out={tmp_path}")
  assert line.startswith("--runs: regression")
  assert f"{field} = {value!r}" in line and f"{field} = {SETTINGS[field]!r}" in line, line
  assert f"--{field}={SETTINGS[field]}" in line
  assert not os.path.exists(tmp_path / "ablation.md")


def test_runs_evaluated_on_other_windows_are_refused(tmp_path, capsys):
  a = make_run(tmp_path, "a", {"hoi": 6.0})
  b = make_run(tmp_path, "b", {"hoi": 7.0})
  path = os.path.join(b, "eval", "eval_step4800.json")
  result = json.load(open(path))
  result["tasks"]["hoi"]["windows"] = 12
  json.dump(result, open(path, "w"))
  line = one_line_error(capsys, f"--runs=unified={a},regression={b}", f"--out={tmp_path}")
  assert line.startswith("--runs: regression") and "other hoi test windows" in line


def test_a_missing_evaluation_names_the_path_and_the_command(tmp_path, capsys):
  a = make_run(tmp_path, "a", {"hoi": 6.0}, settings={"num_steps": 100})
  bare = tmp_path / "bare"
  (bare / "eval").mkdir(parents=True)
  line = one_line_error(capsys, f"--runs=unified={a},per_task={bare}")
  assert line.startswith("--runs: per_task: no evaluation of")
  assert os.path.join(str(bare), "eval", "eval_step*.json") in line
  # the command that writes it, with the settings the other runs were evaluated with
  assert f"python -m experiments.evaluate --workdir={bare} --num_steps=100" in line
  # a requested step that was not evaluated: that file, and which steps there are
  line = one_line_error(capsys, f"--runs=unified={a}@2400")
  assert os.path.join(a, "eval", "eval_step2400.json") in line and "step 4800" in line
  assert f"--workdir={a} --step=2400" in line
  line = one_line_error(capsys, f"--runs=unified={tmp_path / 'nowhere'}")
  assert line.startswith("--runs:") and "nowhere" in line and "no such directory" in line


def test_step_selects_the_evaluation(tmp_path, capsys):
  a = make_run(tmp_path, "a", {"hoi": 6.0}, step=2400)
  make_run(tmp_path, "a", {"hoi": 5.0}, step=4800)  # the newest, the default
  out = tmp_path / "out"
  for args, want in (([], 5.0), (["--step=2400"], 6.0)):
    assert run_main(f"--runs=unified={a}", f"--out={out}", *args) == 0
    capsys.readouterr()
    rows = json.loads((out / "ablation.json").read_text())["tasks"]["hoi"]["protocols"]["omomo"]["rows"]
    assert rows["unified"]["figures"]["mpjpe_cm"]["values"] == [want], args


def test_resumed_rows_are_marked(tmp_path, capsys):
  a = make_run(tmp_path, "a", {"hoi": 6.0}, metrics_steps=[10, 20, 30])
  b = make_run(tmp_path, "b", {"hoi": 7.0}, metrics_steps=[10, 20, 30, 20, 30, 40])  # resumed from step 10
  c = make_run(tmp_path, "c", {"hoi": 8.0}, metrics_steps=[10, 20])
  out = tmp_path / "out"
  assert run_main(f"--runs=unified={a},regression={b},other={c}", "--resumed=other", f"--out={out}") == 0
  capsys.readouterr()
  md = (out / "ablation.md").read_text()
  table_row(md, "HOI, OMOMO", "unified")
  assert table_row(md, "HOI, OMOMO", "regression (resumed)")[0] == "7.00"
  assert table_row(md, "HOI, OMOMO", "other (resumed)")[0] == "8.00"
  assert "metrics.jsonl logs step 20 after step 30" in md
  line = one_line_error(capsys, f"--runs=unified={a}", "--resumed=unifed", f"--out={out}")
  assert line.startswith("--resumed:") and "'unifed'" in line


def test_the_trainers_resume_records_mark_a_row(tmp_path, capsys):
  # A resume from the last checkpoint leaves metrics.jsonl monotone; the trainer's record shows it.
  a = make_run(tmp_path, "a", {"hoi": 6.0}, metrics_steps=[10, 20, 30])
  b = make_run(tmp_path, "b", {"hoi": 7.0}, metrics_steps=[10, 20, 30, 40])
  for step in (20, 30):
    log_lib.append_resume(b, {"step": step, "to_step": 40})
  out = tmp_path / "out"
  assert run_main(f"--runs=unified={a},regression={b}", f"--out={out}") == 0
  capsys.readouterr()
  md = (out / "ablation.md").read_text()
  table_row(md, "HOI, OMOMO", "unified")
  assert table_row(md, "HOI, OMOMO", "regression (resumed)")[0] == "7.00"
  assert "resumes.jsonl: resumed at step 20, 30" in md
  (tmp_path / "b" / "resumes.jsonl").write_text("{not json\n")
  line = one_line_error(capsys, f"--runs=unified={a},regression={b}", f"--out={out}")
  assert line.startswith("--runs:") and "resumes.jsonl is not JSON lines" in line


@pytest.mark.parametrize("value, why", [
    ("runs/unified_tiny", "has no LABEL="),
    ("unified=", "an empty RUN"),
    ("unified=runs/a,,b=runs/b", "an empty item"),
    ("uni fied=runs/a", "label 'uni fied'"),
    ("a=runs/a+", "an empty RUN"),
    ("", "it is empty"),
])
def test_bad_runs_syntax_is_one_line_naming_the_flag(capsys, value, why):
  line = one_line_error(capsys, f"--runs={value}")
  assert line.startswith("--runs: expected LABEL=RUN[+RUN...]") and why in line and f"got {value!r}" in line


def test_bad_runs_syntax_from_the_command_line():
  out = subprocess.run([sys.executable, "-m", "experiments.ablate", "--runs=runs/unified_tiny"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
  assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("--runs: expected LABEL=RUN"), out.stderr
  assert "got 'runs/unified_tiny'" in lines[0]
  out = subprocess.run([sys.executable, "-m", "experiments.ablate", "--help"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
  assert out.returncode == 0 and "python -m experiments.ablate" in out.stdout.split("Examples:")[1]


def test_parse_runs():
  settings = ablate.parse_runs("u=r/a@2400,r/b,p=r/h+r/x@10+r/s,u=r/c,f=r/d/eval/eval_step8.json")
  assert [s.label for s in settings] == ["u", "p", "f"]
  u, p, f = settings
  assert [[(r.path, r.step) for r in seed] for seed in u.seeds] == [[("r/a", 2400)], [("r/b", None)], [("r/c", None)]]
  assert [(r.path, r.step) for r in p.seeds[0]] == [("r/h", None), ("r/x", 10), ("r/s", None)]
  assert f.seeds == [[ablate.RunSpec("r/d/eval/eval_step8.json")]]
  with pytest.raises(ablate.AblateError, match="given twice"):
    ablate.parse_runs("u=r/a,v=r/a")


def test_labels_match_the_report():
  from uniinter_jax.eval import report
  assert (ablate.GT, ablate.MEAN) == (report.GT, report.MEAN)
  others = {n for task, n in report.DEFAULT_SEQUENCES.items() if task != "hhi"}
  assert len(others) == 1 and ablate.DEFAULT_SEQUENCES == f"{others.pop()} per task, {report.DEFAULT_SEQUENCES['hhi']} for HHI"
  assert set(ablate.TASK_ORDER) == set(report.EVAL_TASKS)
