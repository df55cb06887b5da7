"""`python -m experiments.benchmark train --reference=...`: the recipe's training step against the
step that scores the mixture blend through its logits (mixture-logits) or differentiates the
skip's separable filter by autodiff (filter-autodiff), end to end at the tiny scale."""
import re
import subprocess
import sys

import pytest


@pytest.mark.parametrize("reference", ["mixture-logits", "filter-autodiff"])
def test_train_command_against_a_reference(reference):
  cmd = [sys.executable, "-m", "experiments.benchmark", "train", "--scales=tiny", "--steps=1", "--rounds=2",
         f"--reference={reference}"]
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  rows = {m.group(1): m.groups()[1:] for m in re.finditer(
      r"^\| tiny \| 4 \| (ours|reference) \| ([\d.]+) s \| ([\d.]+) s \| ([\d.]+) s \| ([\d.e+-]+) \|$", proc.stdout, re.M)}
  assert set(rows) == {"ours", "reference"}, proc.stdout
  (_, med_o, _, loss_o), (_, med_r, _, loss_r) = rows["ours"], rows["reference"]
  # the first step's loss of both programs: the same function, so float32 rounding of a loss
  # of order 1 printed to 7 digits (a wrong mixture moves it by O(1e-2) or more; the filter's
  # gradient shows only from the second step, so this checks that the reference's program runs)
  assert abs(float(loss_o) - float(loss_r)) <= 1e-5 * abs(float(loss_r)), (loss_o, loss_r)
  ratio = float(re.search(r"^tiny: reference / ours ([\d.]+)x$", proc.stdout, re.M).group(1))
  # the ratio of the unrounded medians, printed to 3 decimals like each median (+-5e-4 each): it
  # lies within the ratios the rounded medians' intervals allow, widened by its own rounding
  h, r, o = 5e-4, float(med_r), float(med_o)
  assert (r - h) / (o + h) - h <= ratio <= (r + h) / (o - h) + h, (ratio, med_r, med_o)
