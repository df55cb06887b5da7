"""Sample motions from a trained run: `python -m experiments.sample --workdir=RUN [--scene=scene.yaml]`.

Conditions come from scene files (`--scene=a.yaml,b.json`, docs/sampling.md) or
from dataset items (`--split=test --task=hoi --indices=0,1`: the run's data
source, synthetic or official). With neither, the first test item of each of the
run's datasets (its config.data.tasks). Per item and sample k it writes, under --out:

  <name>_s<k>.npz  joints f32[T, 22, 3] world metres in the item's own frame, text,
                   step, sampler settings (+ ground_truth f32[T, 22, 3] for dataset items)
  <name>_s<k>.gif  side + top views with the entities (ground truth in green); .mp4 too
                   with --formats=...,mp4 (needs ffmpeg)
  <name>_s<k>.glb  the skeleton at 8 frames and the entities (trimesh glTF)

Options: --num_samples --num_steps --eta --spacing=uniform|quadratic --guidance=none|w --seed --step --no_ema
--formats=npz,gif,glb[,mp4,png] --out (default <workdir>/samples).

Examples:
  python -m experiments.sample --workdir=runs/hoi_tiny
  python -m experiments.sample --workdir=runs/hoi_tiny --scene=examples/scenes/carry_box.yaml --num_samples=2
  python -m experiments.sample --workdir=runs/unified_tiny --split=test --task=hhi --indices=0,1,2
  python -m experiments.sample --workdir=runs/hoi_tiny --scene=my_scene.yaml --guidance=2 --formats=npz,mp4
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import sys
import time

from absl import flags

from experiments import _cli

# A private FlagValues: the flags do not clash with other entry points' in one process
# (tests call `main` directly).
FLAGS = flags.FlagValues()
flags.DEFINE_string("workdir", None, "training run directory (config.json, checkpoints/)", flag_values=FLAGS)
flags.DEFINE_list("scene", [], "scene files (.yaml/.yml/.json), comma-separated", flag_values=FLAGS)
flags.DEFINE_string("split", None, "dataset split for dataset items (e.g. test)", flag_values=FLAGS)
flags.DEFINE_string("task", None, "dataset items: only datasets of this task (hoi|hhi|hsi|compound)",
                    flag_values=FLAGS)
flags.DEFINE_string("dataset", None, "dataset items: only this dataset name (e.g. manip)", flag_values=FLAGS)
flags.DEFINE_list("indices", ["0"], "dataset items: indices within each selected dataset", flag_values=FLAGS)
flags.DEFINE_string("data_root", None, "dataset items: override the run's data.root", flag_values=FLAGS)
flags.DEFINE_integer("num_samples", 1, "samples per item", flag_values=FLAGS)
_cli.define_sampler_flags(FLAGS)
_cli.define_spacing_flag(FLAGS)
flags.DEFINE_string("guidance", "none", "classifier-free guidance weight w, or none", flag_values=FLAGS)
flags.DEFINE_integer("seed", 0, "sampling seed", flag_values=FLAGS)
flags.DEFINE_string("out", None, "output directory (default <workdir>/samples)", flag_values=FLAGS)
flags.DEFINE_integer("step", None, "checkpoint step (default: the latest)", flag_values=FLAGS)
flags.DEFINE_bool("no_ema", False, "use the raw parameters instead of the EMA ones", flag_values=FLAGS)
flags.DEFINE_list("formats", ["npz", "gif", "glb"], "outputs: npz, gif, mp4, png (a still of 4 frames), glb",
                  flag_values=FLAGS)
flags.DEFINE_bool("quiet", False, "no progress lines", flag_values=FLAGS)

FORMATS = ("npz", "gif", "mp4", "png", "glb")
# The library's argument names -> this command's flags (errors name the flag).
_FLAG_ALIASES = {"guidance_weight": "guidance", "samples": "scene", "path": "scene", "scene": "scene"}
DEFAULT_SPLIT = "test"


@dataclasses.dataclass
class Item:
  """One condition: the Sample passed to the generator, what is drawn, where it came from."""
  name: str
  sample: object  # Sample given to Generator.prepare
  display: object  # uniinter_jax.viz.animate.Entities over the whole sequence
  source: str
  has_truth: bool


def parse_guidance(value) -> float | None:
  """'none' / '' / None -> None; a number -> float (ValueError naming --guidance otherwise)."""
  if value is None or str(value).strip().lower() in ("", "none"):
    return None
  try:
    return float(value)
  except ValueError:
    raise ValueError(f"--guidance: expected 'none' or a number, got {value!r}") from None


def _safe(name: str) -> str:
  return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "item"


def scene_items(paths, num_frames: int) -> list[Item]:
  """Items from scene files. The partner's joints are dropped from the Sample given to
  the generator (the pipeline's test-time second-subject swap is for datasets); they
  stay in the display."""
  from uniinter_jax.data import scene_file
  from uniinter_jax.viz.animate import Entities
  out = []
  for p in paths:
    try:
      loaded = scene_file.read_scene(p, num_frames=num_frames)
    except (ValueError, FileNotFoundError, ImportError) as e:  # the file's own errors name it and the field
      raise ValueError(f"--scene: {e}") from e
    s = loaded.sample
    out.append(Item(_safe(s.name), dataclasses.replace(s, partner_joints=None), Entities.from_sample(s, loaded),
                    f"scene:{p}", False))
  return out


def dataset_items(gen, split: str, *, task=None, dataset=None, indices=(0,), data_root=None) -> list[Item]:
  """Items from the run's datasets (`uniinter_jax.run.data.datasets`)."""
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.viz.animate import Entities
  config = gen.config
  if data_root:
    config = config.copy_and_resolve_references()
    config.data.root = data_root
    if config.data.source == "synthetic":
      config.data.source = "auto"
  source, root = data_lib.resolve_source(config)
  dss = data_lib.datasets(config, source, root, split)
  chosen = [d for d in dss if (task is None or d.task == task) and
            (dataset is None or getattr(d, "dataset", None) == dataset or
             (len(d) and d[0].dataset == dataset))]
  if not chosen:
    have = sorted({f"{getattr(d, 'dataset', d[0].dataset if len(d) else '?')}({d.task})" for d in dss})
    raise ValueError(f"--task/--dataset: no dataset of the run matches task={task!r} dataset={dataset!r}; "
                     f"available: {', '.join(have)}")
  swap_rule = bool(gen.pipeline_config.test_second_subject)
  out = []
  for d in chosen:
    for i in indices:
      if not 0 <= int(i) < len(d):
        raise ValueError(f"--indices: {i} is out of range for {getattr(d, 'dataset', d.task)} {split} "
                         f"({len(d)} items)")
      s = d[int(i)]
      swap = swap_rule and s.partner_joints is not None
      out.append(Item(_safe(f"{s.dataset}_{s.name}"), s, Entities.from_sample(s, swap=swap),
                      f"dataset:{s.dataset}/{split}/{int(i)}", True))
  return out


def _fit_point_limits(gen, samples) -> None:
  """Raises the generator's padded point counts to fit user scene files (occupancy does
  not depend on the padding, so this changes nothing for items that already fit)."""
  need = {"max_human_points": 0, "max_object_points": 0, "max_scene_points": 0, "max_dynamic_scene_points": 0}
  for s in samples:
    need["max_human_points"] = max(need["max_human_points"], sum(e.points.shape[-2] for e in s.humans))
    need["max_object_points"] = max(need["max_object_points"], sum(e.points.shape[-2] for e in s.objects))
    need["max_scene_points"] = max(need["max_scene_points"],
                                   sum(e.points.shape[-2] for e in s.scenes if e.points.ndim == 2))
    need["max_dynamic_scene_points"] = max(need["max_dynamic_scene_points"],
                                           sum(e.points.shape[-2] for e in s.scenes if e.points.ndim == 3))
  pc = gen.pipeline_config
  grow = {k: v for k, v in need.items() if v > getattr(pc, k)}
  if grow:
    gen.pipeline_config = dataclasses.replace(pc, **grow)


def run(workdir: str, *, scenes=(), split: str | None = None, task: str | None = None, dataset: str | None = None,
        indices=(0,), data_root: str | None = None, num_samples: int = 1, num_steps: int | None = None, eta: float | None = None,
        guidance: float | None = None, spacing: str = "uniform", seed: int = 0, out: str | None = None,
        step: int | None = None, ema: bool = True, formats=("npz", "gif", "glb"), verbose: bool = True) -> list[str]:
  """Samples every item and writes the outputs; returns the paths written. num_steps, eta:
  None takes the run's config.sampling (`_cli.sampler_settings`)."""
  import jax
  import numpy as np

  from uniinter_jax.generate import Generator
  from uniinter_jax.viz.animate import animate
  from uniinter_jax.viz.export import export_glb

  formats = tuple(formats)
  bad = [f for f in formats if f not in FORMATS]
  if bad or not formats:
    raise ValueError(f"--formats: expected a non-empty list of {FORMATS}, got {list(formats)}")
  if "mp4" in formats and shutil.which("ffmpeg") is None:
    raise RuntimeError("--formats: mp4 needs ffmpeg on PATH; install ffmpeg or drop mp4 (the GIF needs only Pillow)")
  out = out or os.path.join(workdir, "samples")
  num_steps, eta = _cli.sampler_settings(workdir, num_steps, eta)
  t0 = time.time()
  gen = Generator.from_workdir(workdir, step=step, ema=ema)
  if not scenes and not split:
    split = DEFAULT_SPLIT  # nothing chosen: the first test item of each of the run's datasets
    if verbose:
      print(f"no --scene or --split: sampling item {','.join(str(i) for i in indices)} of the run's {split} "
            f"split, each of its datasets ({', '.join(gen.config.data.tasks)})", flush=True)
  T = gen.num_frames
  items = scene_items(scenes, T) if scenes else []
  if split:
    items += dataset_items(gen, split, task=task, dataset=dataset, indices=[int(i) for i in indices],
                           data_root=data_root)
  _fit_point_limits(gen, [it.sample for it in items])
  batch = gen.prepare([it.sample for it in items])
  if verbose:
    print(f"loaded step {gen.step} ({'EMA' if ema else 'raw'} weights) from {workdir}; {len(items)} item(s), "
          f"T = {T}, {num_samples} sample(s) each, {num_steps} DDIM steps, eta {eta:g} ({time.time() - t0:.1f}s)", flush=True)
  grid_joints = gen.sample(batch, jax.random.PRNGKey(int(seed)), num_samples=num_samples, num_steps=num_steps,
                           eta=eta, guidance_weight=guidance, spacing=spacing)
  world = gen.to_world(grid_joints, batch)
  truth = gen.to_world(np.asarray(batch["joints"])[:, None], batch)[:, 0]
  os.makedirs(out, exist_ok=True)
  written = []
  for b, it in enumerate(items):
    start = int(batch["start"][b])
    ents = it.display.crop(start, T)
    gt = truth[b] if it.has_truth else None
    text = batch["text"][b]
    for k in range(int(num_samples)):
      base = os.path.join(out, f"{it.name}_s{k}")
      joints = world[b, k].astype(np.float32)
      if "npz" in formats:
        arrays = dict(joints=joints, joints_grid=grid_joints[b, k].astype(np.float32), text=np.array(text),
                      task=np.array(it.sample.task), source=np.array(it.source), step=np.int64(gen.step),
                      ema=np.bool_(ema), num_steps=np.int64(num_steps), eta=np.float32(eta),
                      spacing=np.array(spacing),
                      guidance=np.float32(np.nan if guidance is None else guidance), seed=np.int64(seed),
                      sample_index=np.int64(k), start_frame=np.int64(start), fps=np.int64(30),
                      origin=np.asarray(batch["origin"][b], np.float32), yaw=np.float32(batch["yaw"][b]),
                      workdir=np.array(os.path.abspath(workdir)))
        if gt is not None:
          arrays["ground_truth"] = gt.astype(np.float32)
        np.savez(base + ".npz", **arrays)
        written.append(base + ".npz")
      title = f"{text}  [step {gen.step}, sample {k}]"
      for ext in ("gif", "mp4", "png"):
        if ext in formats:
          written.append(animate(joints, ents, f"{base}.{ext}", title=title, ground_truth=gt))
      if "glb" in formats:
        written.append(export_glb(base + ".glb", joints, ents, ground_truth=gt))
  if verbose:
    for p in written:
      print(f"wrote {p}")
    print(f"done in {time.time() - t0:.1f}s", flush=True)
  return written


def main(argv=None) -> int:
  argv = list(sys.argv if argv is None else argv)
  status = _cli.help_or_parse(__doc__, FLAGS, argv)
  if status is not None:
    return status
  if not FLAGS.workdir:
    return _cli.fail("--workdir: required: a training run directory (config.json, checkpoints/), "
                     "e.g. --workdir=runs/hoi_tiny")
  if not os.path.isdir(FLAGS.workdir):
    return _cli.fail(f"--workdir: expected a training run directory, got {FLAGS.workdir!r} (no such directory)")
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  try:
    guidance = parse_guidance(FLAGS.guidance)
    run(FLAGS.workdir, scenes=FLAGS.scene, split=FLAGS.split, task=FLAGS.task, dataset=FLAGS.dataset,
        indices=FLAGS.indices, data_root=FLAGS.data_root, num_samples=FLAGS.num_samples,
        num_steps=FLAGS.num_steps, eta=FLAGS.eta, guidance=guidance, spacing=FLAGS.spacing, seed=FLAGS.seed,
        out=FLAGS.out, step=FLAGS.step, ema=not FLAGS.no_ema, formats=FLAGS.formats, verbose=not FLAGS.quiet)
  except (ValueError, FileNotFoundError, RuntimeError) as e:
    msg = _cli.flag_error(e, _FLAG_ALIASES) or _cli.flag_error(e, list(FLAGS))
    if msg is None:
      raise
    for lib, flag in _FLAG_ALIASES.items():
      msg = msg.replace(f"--{lib}:", f"--{flag}:", 1) if msg.startswith(f"--{lib}:") else msg
    return _cli.fail(msg)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
