"""`python -m experiments.benchmark floor`: the matrix products of a compiled program, counted
from its optimised HLO with loop trip counts, and the command end to end at the tiny scale."""
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from experiments.benchmarks import _measure, floor


def _records(fn, *args):
  records, unknown = floor.matmul_records(jax.jit(fn).lower(*args).compile().as_text())
  return records, unknown


def _total(records, op="dot"):
  return sum(r["flops"] * r["count"] for r in records if r["op"] == op)


def test_products_in_nested_loops_count_their_trip_counts():
  # each product depends on the loop carry, so XLA can neither hoist it nor fold it away
  def fn(x, w, a, b):
    def inner(_, h):
      return jnp.tanh(h @ w)

    def outer(_, h):
      return jax.lax.fori_loop(0, 4, inner, h) * 0.5

    h = jax.lax.fori_loop(0, 3, outer, x)            # 12 products [64, 64] @ [64, 64]
    return h, jnp.einsum("bij,bjk->bik", a, b)       # one batched [3, 8, 5] @ [3, 5, 6]

  x, w = jnp.ones((64, 64)), jnp.ones((64, 64)) * 0.01
  a, b = jnp.ones((3, 8, 5)), jnp.ones((3, 5, 6))
  records, unknown = _records(fn, x, w, a, b)
  assert unknown == []
  assert _total(records) == 12 * 2 * 64 * 64 * 64 + 2 * 3 * 8 * 6 * 5
  batched = [r for r in records if r["lhs_batch"]]
  assert len(batched) == 1 and batched[0]["count"] == 1 and batched[0]["lhs_contracting"] == (2,)


def test_a_loop_without_a_known_trip_count_is_reported():
  def fn(x, w):
    return jax.lax.while_loop(lambda h: jnp.sum(h) < 1e3, lambda h: h @ w + 1.0, x)

  records, unknown = _records(fn, jnp.ones((16, 16)), jnp.ones((16, 16)))
  assert len(unknown) == 1
  assert _total(records) == 2 * 16 * 16 * 16     # counted once


def test_convolutions_are_counted():
  def fn(x, k):
    return jax.lax.conv_general_dilated(x, k, (1, 1, 1), "SAME", dimension_numbers=("NDHWC", "DHWIO", "NDHWC"))

  records, _ = _records(fn, jnp.ones((2, 6, 6, 6, 5)), jnp.ones((3, 3, 3, 5, 7)))
  assert _total(records, "convolution") == 2 * (2 * 6 * 6 * 6 * 7) * (27 * 5)


def test_not_hlo_text_is_an_error():
  with pytest.raises(ValueError, match="ENTRY"):
    floor.matmul_records("not an hlo module")


def test_time_product_rejects_an_integer_product():
  with pytest.raises(ValueError, match="floating dtype"):
    floor.time_product(("s32", (4, 4), (4, 4), (1,), (0,), (), ()), 1)


def test_floor_command_on_the_tiny_step(tmp_path):
  out = tmp_path / "floor.json"
  cmd = [sys.executable, "-m", "experiments.benchmark", "floor", "--scale=tiny", "--batch=2", "--steps=1",
         "--repeats=1", "--split-runs=1", f"--json={out}"]
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  assert "program / floor" in proc.stdout and "training step" in proc.stdout
  rep = json.loads(out.read_text())
  rows = rep["products"]
  assert rep["cpu_model"] == _measure.cpu_model() and rep["cpu_model"] in proc.stdout
  assert rep["loops_without_trip_count"] == []
  assert rep["matmul_gflop"] == pytest.approx(sum(r["gflop"] for r in rows))
  assert rep["gemm_floor_s"] == pytest.approx(sum(r["total_s"] for r in rows))
  assert all(r["total_s"] == pytest.approx(r["per_call_s"] * r["count"]) for r in rows)
  assert [r["total_s"] for r in rows] == sorted((r["total_s"] for r in rows), reverse=True)
  # the tiny step's forward and backward: at least the 352-channel output conv's three products
  assert sum(r["count"] for r in rows) >= 3 and rep["median_s"] > 0 and rep["case"] == "step"
  # the split of the rest: the recipe's joint-wise skip and the im2col / shift-sum loops are found
  groups = rep["split"]["groups"]
  assert groups["joint-wise skip"] > 0 and groups["conv gather / scatter (im2col, shift-sum)"] > 0
  assert "| joint-wise skip |" in proc.stdout


def test_floor_command_on_the_tiny_ddim_sample(tmp_path):
  out = tmp_path / "floor.json"
  cmd = [sys.executable, "-m", "experiments.benchmark", "floor", "--case=ddim", "--scale=tiny", "--ddim-steps=3",
         "--batch=1", "--steps=1", "--repeats=1", "--split-runs=0", f"--json={out}"]
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  rep = json.loads(out.read_text())
  assert rep["case"] == "ddim" and rep["batch"] == 1 and rep["loops_without_trip_count"] == []
  # the scan runs the denoiser once per step: the per-call figures are the sample's over 3
  assert rep["per_call_s"] == pytest.approx(rep["median_s"] / 3)
  assert rep["floor_per_call_s"] == pytest.approx(rep["gemm_floor_s"] / 3)
  assert rep["matmul_gflop_per_call"] == pytest.approx(rep["matmul_gflop"] / 3)
  # forward only (no gradient products): the 352-channel output conv's product once a call
  out_conv = [r for r in rep["products"] if 352 in r["rhs"] and 432 in r["lhs"]]
  assert out_conv and sum(r["count"] for r in out_conv) == 3
  assert "per denoiser call" in proc.stdout and "split" not in rep
  # the tiny recipe's sampler (config.sampling): a noise volume drawn every step at eta 1
  assert rep["eta"] == 1.0 and "calls at eta 1, batch 1" in proc.stdout


def test_floor_flags_are_checked():
  for flag, message in (("--steps=0", "--steps: expected >= 1, got 0"),
                        ("--ddim-steps=0", "--ddim-steps: expected >= 1, got 0"),
                        ("--split-runs=-1", "--split-runs: expected >= 0, got -1"),
                        ("--eta=-0.5", "--eta: expected >= 0, got -0.5"),
                        ("--eta=1", "--eta: sets the DDIM sample's eta, which --case=step does not draw")):
    proc = subprocess.run([sys.executable, "-m", "experiments.benchmark", "floor", flag], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr, (flag, proc.stderr)


def test_cpu_model_reads_the_first_processor(tmp_path):
  info = tmp_path / "cpuinfo"
  info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 1\n"
                  "model name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 fma\n\n"
                  "processor\t: 1\nmodel name\t: other\nflags\t\t: avx512f amx_tile\n")
  assert _measure.cpu_model(str(info)) == "AMD EPYC (family 25, model 1; avx2)"
  info.write_text("model name\t: Intel Xeon\ncpu family\t: 6\nmodel\t\t: 143\nflags\t\t: avx2 avx512f amx_tile\n")
  assert _measure.cpu_model(str(info)) == "Intel Xeon (family 6, model 143; avx2, avx512f, amx_tile)"
