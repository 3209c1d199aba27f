"""`eyehand bench loop` runs its trials in the one harness (tools/eval/runner.py), both clocks."""

import re
import subprocess

import pytest


@pytest.mark.slow
def test_bench_loop_times_an_engineered_trial_in_both_clocks(eyehand_cmd):
    out = subprocess.run([*eyehand_cmd, "bench", "loop", "--trials", "1"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    latency = re.search(r"^engineered seed 300 +([\d.]+) / ([\d.]+)", out.stdout, re.M)
    assert latency and 0 < float(latency[1]) <= float(latency[2]), out.stdout  # command: median <= p99, in ms
    cost = re.search(r"^engineered seed 300 +\w+ +(\d+) +(\d+) +(\d+) +(\d+)", out.stdout, re.M)
    assert cost, out.stdout
    moves, probes, steps, returns = map(int, cost.groups())
    assert moves == probes + steps + returns and probes > 0, out.stdout
    rate = re.search(r"^  engineered +([\d.]+) moves/s", out.stdout, re.M)
    assert rate and float(rate[1]) > 0, out.stdout
