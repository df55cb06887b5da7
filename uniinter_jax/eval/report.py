"""Runs the protocols (`uniinter_jax.eval.protocols`) over trained runs and writes tables.

`evaluate_runs(workdir, baselines, settings)` evaluates a run (and baseline runs, the same
way) on the test windows of each of its tasks, next to two reference rows:

  ground truth  the test windows scored against themselves (MPJPE 0, contact F1 1; foot
                sliding, Goal Dist, Partner Dist and penetration of the data itself). For
                ReGenNet's FID the ground truth row compares the *train* split's windows
                with the test split's: the real-vs-real level a generator can hope for.
  mean motion   one prediction for every window: the mean of the train split's windows
                of that task (grid frame), the classic motion-prediction baseline.

Every window is scored in its world frame (`Generator.to_world`), as the peers score theirs.

The synthetic benchmark's compound task (carry an object to a partner standing in a scene)
is scored when the run trained on it (data.include_compound) or when `tasks` names it: its
test split is then built from the synthetic generator, so a run trained on hoi / hhi / hsi
only is scored zero-shot on the same windows. The carrier is the subject of every compound
window (the pipeline's second-subject rule of two-person data is not applied to it) and
the partner's joints come with the window for its Partner Dist.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import time
from typing import Callable

import jax
import numpy as np

from uniinter_jax import diffusion
from uniinter_jax.data import pipeline, synthetic
from uniinter_jax.eval import protocols as P
from uniinter_jax.generate import DEFAULT_CHUNK, Generator
from uniinter_jax.models import count_params
from uniinter_jax.run import data as data_lib

GT, MEAN = "ground truth", "mean motion"
WINDOW_MODES = ("sliding", "official")
EVAL_TASKS = tuple(P.TASK_PROTOCOLS)
# Test sequences per task when Settings.num_sequences is None. FID and Diversity are statistics
# of a distribution: their covariance of the evaluator's 64 features needs about as many windows,
# from more than one action class. The synthetic benchmark's first 2 HHI test sequences are 8
# windows of one class ("wave"); its first 16 are 64 windows of four of the five HHI classes.
# HOI and HSI score each window on its own.
DEFAULT_SEQUENCES = {"hoi": 2, "hhi": 16, "hsi": 2, "compound": 2}

# (key, column header, digits) per protocol, in table order.
COLUMNS = {
    "omomo": [("mpjpe_cm", "MPJPE (cm)", 2), ("troot_cm", "T-root (cm)", 2), ("foot_sliding", "FS", 3),
              ("contact_precision", "C prec", 3), ("contact_recall", "C rec", 3),
              ("contact_accuracy", "C acc", 3), ("contact_f1", "C F1", 3)],
    "trumans": [("goal_dist_cm", "Goal Dist (cm)", 2), ("foot_sliding", "FS", 3), ("mpjpe_cm", "MPJPE (cm)", 2),
                ("troot_cm", "T-root (cm)", 2)],
    "regennet": [("fid", "FID", 3), ("diversity", "Diversity", 3), ("multimodality", "MultiModality", 3)],
    "compound": [("mpjpe_cm", "MPJPE (cm)", 2), ("troot_cm", "T-root (cm)", 2), ("foot_sliding", "FS", 3),
                 ("contact_precision", "C prec", 3), ("contact_recall", "C rec", 3), ("contact_f1", "C F1", 3),
                 ("partner_dist_cm", "Partner Dist (cm)", 2), ("penetration_cm", "Pene (cm)", 2),
                 ("penetration_rate", "Pene rate", 3)],
}
COLUMNS["chois"] = COLUMNS["omomo"]

PROTOCOL_TITLES = {
    "omomo": "HOI, OMOMO protocol (best of {S} samples by MPJPE)",
    "chois": "HOI, CHOIS protocol (one sample; mean +- 95% CI over {S} single-sample repetitions)",
    "trumans": "HSI, TRUMANS metrics (one sample; mean +- 95% CI over {S} repetitions)",
    "regennet": "HHI, ReGenNet protocol (FID / Diversity / MultiModality; mean +- 95% CI over {S} seeds)",
    "compound": "Compound, carry an object to a partner in a scene (one sample; mean +- 95% CI over {S} repetitions)",
}


@dataclasses.dataclass(frozen=True)
class Settings:
  """What an evaluation draws.

  num_sequences: test sequences of every task (0: the whole split; None: `DEFAULT_SEQUENCES`,
  2 per task and 16 for HHI). windows: "sliding" (every
  window of T frames tiling each sequence, `pipeline.window_starts`, as OMOMO evaluates
  long sequences) or "official" (the official start frame only). num_samples: HOI samples
  per window; repetitions: HHI / HSI samples per window (the protocol's seeds).
  """
  split: str = "test"
  num_sequences: int | None = None
  windows: str = "sliding"
  num_samples: int = 20
  repetitions: int = 3
  num_steps: int = 10
  eta: float = 0.0
  spacing: str = "uniform"
  guidance: float | None = None
  seed: int = 0
  chunk: int = DEFAULT_CHUNK

  def __post_init__(self):
    for f in ("num_samples", "repetitions", "num_steps", "chunk"):
      if int(getattr(self, f)) < 1:
        raise ValueError(f"{f}: expected >= 1, got {getattr(self, f)}")
    if self.num_sequences is not None and int(self.num_sequences) < 0:
      raise ValueError(f"num_sequences: expected >= 0 (0 = all) or None (DEFAULT_SEQUENCES), "
                       f"got {self.num_sequences}")
    diffusion.check_spacing(self.spacing)
    if self.windows not in WINDOW_MODES:
      raise ValueError(f"windows: expected one of {WINDOW_MODES}, got {self.windows!r}")

  def samples_for(self, task: str) -> int:
    return int(self.num_samples) if task == "hoi" else int(self.repetitions)

  def sequences_for(self, task: str) -> int:
    """Test sequences of `task` (0: the whole split)."""
    if self.num_sequences is None:
      return DEFAULT_SEQUENCES[check_tasks([task])[0]]
    return int(self.num_sequences)


def check_tasks(tasks) -> list[str]:
  """`tasks` as a list, each one of EVAL_TASKS (ValueError naming `tasks` otherwise)."""
  tasks = list(tasks)
  for t in tasks:
    if t not in EVAL_TASKS:
      raise ValueError(f"tasks: expected a subset of {', '.join(EVAL_TASKS)} (comma-separated), got {t!r}")
  return tasks


def default_tasks(config) -> list[str]:
  """The tasks a run is evaluated on by default: its config.data.tasks, and compound when it
  trained on it (data.include_compound, synthetic benchmark)."""
  tasks = [t for t in config.data.tasks if t in EVAL_TASKS]
  if config.data.get("include_compound", False) and "compound" not in tasks \
      and data_lib.resolve_source(config)[0] == "synthetic":
    tasks.append("compound")
  return tasks


def task_samples(config, task: str, split: str, limit: int = 0) -> list:
  """The first `limit` (0: all) samples of `task` in `split` of the run's data source.

  compound exists in the synthetic benchmark only; when the run did not train on it, its
  split comes from the same generator settings (`data.synthetic_config`), which give the
  samples a run trained with data.include_compound sees."""
  source, root = data_lib.resolve_source(config)
  sets = [d for d in data_lib.datasets(config, source, root, split) if d.task == task]
  if not sets and task == "compound":
    if source != "synthetic":
      raise ValueError(f"tasks: compound is a task of the synthetic benchmark only; the run's data is "
                       f"{source} (evaluate {', '.join(t for t in EVAL_TASKS if t != 'compound')})")
    sets = [synthetic.SyntheticDataset(data_lib.synthetic_config(config, ("compound",)), split, "compound")]
  if not sets:
    raise ValueError(f"tasks: the run's data has no {task!r} datasets (config.data.tasks = "
                     f"{list(config.data.tasks)})")
  out = []
  for d in sets:
    for i in range(len(d)):
      if limit and len(out) >= limit:
        return out
      out.append(d[i])
  return out


def windows(gen: Generator, samples: list, mode: str, *, text_features: bool = True) -> dict:
  """The prepared evaluation windows of `samples` (see `Settings.windows`), collated, with
  `is_last` bool[W] (the window ends on its sequence's last frame) and `sequence` int[W];
  `text_features` as `Generator.prepare`.

  Compound samples keep the carrier as the subject (their partner_joints are not swapped
  in) and, when every sample is one, the batch gains `partner_joints` f32[W, T, 22, 3], the
  partner's joints in each window's grid frame."""
  T = gen.num_frames
  reps, starts, last, seq, partner = [], [], [], [], []
  for i, s in enumerate(samples):
    L = s.num_frames
    st = pipeline.window_starts(L, T) if mode == "sliding" else [pipeline.official_start_frame(s.dataset, L, T)]
    carrier = s
    if s.task == "compound":
      if s.partner_joints is None:
        raise ValueError(f"sample {s.dataset}/{s.name}: a compound sample needs partner_joints (the partner)")
      carrier = dataclasses.replace(s, partner_joints=None, subject_body=None)
    for a in st:
      reps.append(carrier)
      starts.append(a)
      last.append(a + T == L)
      seq.append(i)
      if s.task == "compound":
        partner.append(np.asarray(s.partner_joints[a:a + T], np.float32))
  batch = gen.prepare(reps, starts, text_features=text_features)
  batch["is_last"] = np.asarray(last)
  batch["sequence"] = np.asarray(seq)
  if partner and len(partner) == len(reps):
    batch["partner_joints"] = Generator.from_world(np.stack(partner), batch)
  return batch


def _labels(evaluator, texts) -> tuple[np.ndarray, list[str]]:
  """(int64 labels 0..L-1 of the classes that occur, those L class names in label order)."""
  from uniinter_jax.eval.evaluator import action_label
  names = list(evaluator.class_names)
  idx = []
  for t in texts:
    lab = action_label(t)
    if lab not in names:
      raise ValueError(f"caption {t!r}: its action class {lab!r} is not one of the evaluator's {names}")
    idx.append(names.index(lab))
  # MultiModality needs classes 0..L-1 all present: renumber the classes that occur.
  present, labels = np.unique(np.asarray(idx), return_inverse=True)
  return labels.astype(np.int64), [names[i] for i in present]


def _score(protocol: str, preds, batch, *, labels=None, evaluator=None, seed=0, reference=None,
           reference_labels=None) -> dict:
  gts = np.asarray(batch["joints"])
  # The motion protocols score each window in its world frame, as the peers do: foot sliding
  # takes heights above a floor estimated from the toes, 0 where no toe is ever static (a
  # jittery motion), which is the world's floor but 0.9 m above the grid frame's. MPJPE, T-root,
  # contact and goal distances are the same in either frame (the change of frame is rigid).
  world = lambda x: Generator.to_world(np.asarray(x), batch)  # noqa: E731
  if protocol in ("omomo", "chois"):
    fn = P.omomo if protocol == "omomo" else P.chois
    return fn(world(preds), world(gts), world(batch["object_points"]), np.asarray(batch["object_mask"]))
  if protocol == "trumans":
    if not np.all(batch["has_goal"]):
      raise ValueError("trumans: every HSI window needs a goal (Sample.goal)")
    goals = world(np.asarray(batch["goal"])[:, None])[:, 0]
    return P.trumans(world(preds), world(gts), goals, batch.get("is_last"))
  if protocol == "compound":
    if "partner_joints" not in batch:
      raise ValueError("compound: every window needs the partner's joints (report.windows of compound samples)")
    # Partner Dist where the sequence ends; with no such window (--windows=official on sequences
    # longer than T) at each window's own last frame
    final = batch.get("is_last")
    if final is not None and not np.any(final):
      final = None
    fig = P.compound(world(preds), world(gts), world(batch["object_points"]), np.asarray(batch["object_mask"]),
                     world(batch["partner_joints"]), world(batch["scene_points"]), np.asarray(batch["scene_mask"]),
                     final)
    fig["partner_dist_at"] = "window end" if final is None else "sequence end"
    return fig
  if protocol == "regennet":
    if reference is not None:  # the ground-truth row: train windows against the test set
      return P.regennet(reference[:, None], gts, reference_labels, evaluator.embed, seed=seed)
    return P.regennet(preds, gts, labels, evaluator.embed, seed=seed)
  raise ValueError(f"protocol: expected one of {P.PROTOCOLS}, got {protocol!r}")


def _run_label(gen: Generator, workdir: str) -> str:
  return f"{os.path.basename(os.path.normpath(workdir))} ({gen.setup.model.representation}, step {gen.step})"


def evaluate_runs(workdir: str, baselines: list[str], settings: Settings, *, tasks: list[str] | None = None,
                  step: int | None = None, ema: bool = True, evaluator_dir: str | None = None,
                  evaluator_config=None, progress: Callable[[str], None] | None = None) -> dict:
  """Evaluates `workdir` (at `step`) and each baseline workdir (latest step) on `tasks`
  (default `default_tasks` of the run's config; any of EVAL_TASKS, compound included for a
  run that did not train on it).

  The HHI protocol's motion evaluator is loaded from (or trained into) `evaluator_dir`
  (default: `<parent of workdir>/evaluators`) with `evaluator_config` (default
  `EvaluatorConfig(num_frames=T)`).

  Returns a JSON-able dict: runs, settings, evaluator, and per task the windows and per
  protocol {"rows": {row label: figures}, "wall_s": {row label: seconds}}.
  """
  say = progress or (lambda s: None)
  if tasks:
    tasks = check_tasks(tasks)
  gens = [Generator.from_workdir(workdir, step=step, ema=ema, chunk=settings.chunk)]
  gens += [Generator.from_workdir(b, ema=ema, chunk=settings.chunk) for b in baselines]
  dirs = [workdir] + list(baselines)
  main = gens[0]
  for g, d in zip(gens[1:], dirs[1:]):
    if g.num_frames != main.num_frames or tuple(g.grid.shape) != tuple(main.grid.shape):
      raise ValueError(f"baseline_workdir {d}: T = {g.num_frames}, grid {g.grid.shape} differ from the run's "
                       f"T = {main.num_frames}, grid {main.grid.shape}; the rows would not be comparable")
  tasks = list(tasks or default_tasks(main.config))
  runs = [{"label": _run_label(g, d), "workdir": os.path.abspath(d), "step": g.step, "ema": g.ema,
           "representation": g.setup.model.representation, "parameters": count_params(g.variables),
           "text_encoder": data_lib.text_encoder_kind(g.config)} for g, d in zip(gens, dirs)]
  result = {"runs": runs, "settings": dataclasses.asdict(settings), "evaluator": None, "tasks": {}}

  evaluator = None
  if "hhi" in tasks:
    source, _ = data_lib.resolve_source(main.config)
    if source != "synthetic":
      raise ValueError("tasks: the HHI protocol's motion evaluator is trained on the synthetic benchmark's "
                       "action classes; on official data, evaluate hoi / hsi only (--tasks=hoi,hsi)")
    from uniinter_jax.eval.evaluator import evaluator_path, get_or_train_evaluator, jsonable
    cache = evaluator_dir or os.path.join(os.path.dirname(os.path.abspath(workdir)), "evaluators")
    evaluator = get_or_train_evaluator(cache, main.num_frames, evaluator_config, log=say)
    result["evaluator"] = {"path": evaluator_path(cache, main.num_frames), "config": evaluator.config.to_dict(),
                           "report": jsonable(evaluator.report)}

  # The mean motion's and the ground-truth FID's train windows are numpy work: one thread
  # builds them, task by task, while the sampler runs (no text features: the text cache stays
  # this thread's).
  pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="train-windows")
  try:
    references = {task: pool.submit(_train_windows, main, task, settings.windows) for task in tasks}
    for task in tasks:
      result["tasks"][task] = _evaluate_task(task, main, gens, runs, settings, evaluator, references[task], say)
  finally:
    pool.shutdown(wait=False, cancel_futures=True)
  return result


def _train_windows(gen: Generator, task: str, mode: str) -> dict:
  return windows(gen, task_samples(gen.config, task, "train", 0), mode, text_features=False)


def _evaluate_task(task: str, main: Generator, gens: list, runs: list, settings: Settings, evaluator,
                   reference, say: Callable[[str], None]) -> dict:
  """`evaluate_runs`' entry of one task; `reference`: a future of its `_train_windows`."""
  samples = task_samples(main.config, task, settings.split, settings.sequences_for(task))
  batch = windows(main, samples, settings.windows)
  if task == "hsi" and not np.any(batch["is_last"]):
    # Goal Dist is where the sequence ends (TRUMANS); checked before any sampling
    raise ValueError(f"windows: Goal Dist needs a window that ends on its sequence's last frame; with "
                     f"windows={settings.windows!r} none of the {len(samples)} HSI sequences' windows does "
                     f"(T = {main.num_frames}); use windows='sliding'")
  n, S = len(batch["name"]), settings.samples_for(task)
  protos = P.TASK_PROTOCOLS[task]
  entry = {"sequences": len(samples), "windows": n, "samples_per_window": S,
           "names": [f"{a}@{b}" for a, b in zip(batch["name"], batch["start"].tolist())],
           "protocols": {p: {"rows": {}, "wall_s": {}} for p in protos}}
  say(f"{task}: {len(samples)} {settings.split} sequences, {n} windows, {S} samples each, {', '.join(protos)}")
  labels = None
  if task == "hhi":  # FID compares distributions: which classes the test windows hold
    labels, entry["action_classes"] = _labels(evaluator, batch["text"])
  rows = []
  for g, run in zip(gens, runs):
    t0 = time.perf_counter()
    # a run prepared in another frame (data.canonical_heading) samples in its own frame, and its
    # motions are scored in the main run's (the same windows, the same world)
    own = g.pipeline_config.canonical_heading != main.pipeline_config.canonical_heading
    gb = windows(g, samples, settings.windows) if own else batch
    preds = g.sample(gb, jax.random.PRNGKey(settings.seed), num_samples=S, num_steps=settings.num_steps,
                     eta=settings.eta, guidance_weight=settings.guidance, spacing=settings.spacing)
    if own:
      preds = Generator.from_world(g.to_world(preds, gb), batch)
    dt = time.perf_counter() - t0
    say(f"  {run['label']}: {n * S} samples in {dt:.1f} s")
    rows.append((run["label"], preds, dt))
  train_batch = reference.result()
  train_joints = np.asarray(train_batch["joints"])
  mean = train_joints.mean(axis=0)
  rows = [(GT, np.asarray(batch["joints"])[:, None], 0.0),
          (MEAN, np.broadcast_to(mean, (n, 1) + mean.shape).copy(), 0.0)] + rows
  for label, preds, dt in rows:
    for p in protos:
      kw = {}
      if p == "regennet":
        kw = {"labels": labels, "evaluator": evaluator, "seed": settings.seed}
        if label == GT:
          kw["reference"] = train_joints
          kw["reference_labels"] = _labels(evaluator, train_batch["text"])[0]
      entry["protocols"][p]["rows"][label] = _score(p, preds, batch, **kw)
      entry["protocols"][p]["wall_s"][label] = dt
  return entry


def _fmt(fig: dict, key: str, digits: int) -> str:
  if key not in fig:
    return "-"
  s = f"{fig[key]:.{digits}f}"
  if f"{key}_ci" in fig and fig[f"{key}_ci"] > 0:
    s += f" +- {fig[f'{key}_ci']:.{digits}f}"
  return s


def markdown(result: dict) -> str:
  """The evaluation as markdown: what was evaluated, then one table per protocol."""
  s = result["settings"]
  lines = ["# Evaluation", ""]
  for r in result["runs"]:
    lines.append(f"- run `{r['label']}`: {r['workdir']}, {'EMA' if r['ema'] else 'raw'} weights, "
                 f"{r['parameters']:,} parameters, text encoder {r['text_encoder']}")
  g = "none" if s["guidance"] is None else s["guidance"]
  lines.append(f"- split `{s['split']}`, DDIM {s['num_steps']} steps ({s.get('spacing', 'uniform')}), eta {s['eta']}, guidance {g}, seed {s['seed']}")
  ev = result.get("evaluator")
  if ev:
    rep = ev.get("report", {})
    acc = rep.get("test_accuracy")
    lines.append(f"- motion evaluator (FID / Diversity / MultiModality): {ev['path']}"
                 + (f", test accuracy {acc:.3f}" if acc is not None else ""))
  if "wall_s" in result:
    lines.append(f"- wall time {result['wall_s']:.0f} s")
  for task, entry in result["tasks"].items():
    for p, block in entry["protocols"].items():
      title = PROTOCOL_TITLES[p].format(S=entry["samples_per_window"])
      classes = ""
      if "action_classes" in entry:
        classes = f" of {len(entry['action_classes'])} action classes ({', '.join(entry['action_classes'])})"
      lines += ["", f"## {title}", "",
                f"{entry['sequences']} {s['split']} sequences, {entry['windows']} windows ({s['windows']}){classes}, "
                f"{entry['samples_per_window']} samples per window.", ""]
      cols = COLUMNS[p]
      lines.append("| row | " + " | ".join(c[1] for c in cols) + " | sampling (s) |")
      lines.append("|---|" + "---|" * (len(cols) + 1))
      for label, fig in block["rows"].items():
        wall = block["wall_s"].get(label, 0.0)
        cells = [_fmt(fig, k, d) for k, _, d in cols] + [f"{wall:.0f}" if wall else "-"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
      if p == "compound":
        gt = block["rows"].get(GT, {})
        if "final_windows" in gt:
          where = (f"at the last frame of each of the {gt['final_windows']} windows (none ends on its sequence's "
                   f"last frame)" if gt.get("partner_dist_at") == "window end" else
                   f"over the {gt['final_windows']} windows that end on their sequence's last frame")
          lines += ["", f"Partner Dist {where}; the ground truth row is where the data stops (the target, not 0). "
                        f"The carrier is the subject of every window."]
      if p == "regennet":
        gt = block["rows"].get(GT, {})
        if "gt_diversity" in gt:
          lines += ["", f"Ground-truth row: train-split windows against the test windows (real vs real). "
                        f"Diversity of the test windows themselves: {gt['gt_diversity']:.3f}."]
  return "\n".join(lines) + "\n"
