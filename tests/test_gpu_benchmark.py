"""The prepared accelerator benchmark (`python -m experiments.benchmark gpu`): its batch search,
peak lookup and MFU arithmetic, and one real end-to-end run on this CPU at the tiny scale."""
from __future__ import annotations

import json

import pytest

from experiments.benchmarks import gpu
from uniinter_jax.models import analytic_forward_flops


def test_peak_lookup_by_device_kind():
  assert gpu.peak_tflops("NVIDIA H100 80GB HBM3") == 989.4
  assert gpu.peak_tflops("NVIDIA H100 PCIe") == 756.0
  assert gpu.peak_tflops("NVIDIA H200") == 989.4
  assert gpu.peak_tflops("NVIDIA A100-SXM4-80GB") == 312.0
  assert gpu.peak_tflops("cpu") is None


def test_batch_search_from_the_batch_one_program():
  one = {"bytes_limit": 80e9, "xla_bytes": 10e9, "xla_temp_bytes": 8e9}  # 2 GB fixed, 8 GB per sample
  assert gpu.search_batch(one, 64) == 8  # (72 - 2) / 8 = 8.75 -> 8
  assert gpu.search_batch(one, 4) == 4
  assert gpu.search_batch({**one, "bytes_limit": 9e9}, 64) == 1
  assert gpu.search_batch({**one, "bytes_limit": None}, 16) == 16  # no device limit: --max-batch


def test_markdown_reports_mfu_and_failures():
  results = {"scale": "paper", "attention": "chunked", "chunk": 2048, "failed": [(16, "RESOURCE_EXHAUSTED")],
             "step": {"device_kind": "NVIDIA H100 80GB HBM3", "batch": 8, "compile_s": 60.0, "min_s": 1.0,
                      "median_s": 1.1, "samples_per_s": 8 / 1.1, "model_flops": 5.5e13, "peak_tflops": 989.4,
                      "mfu": 5.5e13 / 1.1 / 989.4e12, "device_peak_bytes": 7e10}}
  text = gpu.markdown(results)
  assert "| 8 | 60.0 s | 1.000 / 1.100 s | 7.27 | 55.00 | 5.1 % of 989 TFLOP/s | 70.00 GB |" in text
  assert "batch 16 did not run: RESOURCE_EXHAUSTED" in text


def test_end_to_end_on_cpu_tiny(tmp_path):
  assert gpu.main(["--scale", "tiny", "--steps", "1", "--no-ddim", "--max-batch", "1", "--chunk", "512",
                   "--peak-tflops", "1.0", "--out", str(tmp_path)]) == 0
  results = json.loads((tmp_path / "gpu_benchmark.json").read_text())
  s = results["step"]
  assert s["batch"] == 1 and s["finite"] and s["platform"] == "cpu"
  setup, _, _ = gpu.build("tiny", 1, "chunked", 512)
  assert s["model_flops"] == pytest.approx(3.0 * analytic_forward_flops(setup.model, 1))
  assert s["samples_per_s"] == pytest.approx(1.0 / s["median_s"])
  assert s["mfu"] == pytest.approx(s["model_flops"] / s["median_s"] / 1e12)
  assert setup.model.dtype == "bfloat16" and setup.model.remat and setup.loss.fused
  assert "| 1 |" in (tmp_path / "gpu_benchmark.md").read_text()
