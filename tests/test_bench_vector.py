"""The batched rows of ``formation-env bench env`` print every row they promise (figures are not asserted here:
speed is measured by the benchmark itself, on a shared machine)."""

import re

from baselines.bench_vector import run_vector_bench, time_vector


def test_vector_bench_prints_headline_scaling_and_fifty_followers():
    out = run_vector_bench(0.05, torch_rounds=0)
    for name in ("parallel_env paper-5 loop x64", "vector_env paper-5 x1024", "vector_env paper-5 x1 ",
                 "vector_env paper-5 x16", "vector_env paper-5 x256", "vector_env ring-50 x256",
                 "parallel_env ring-50 loop x1", "vector_env ring-50 x64", "load average"):
        assert name in out, name
    headline = re.search(r"headline: paper-5 x 1024: ([\d,]+) agent-steps/s, ([\d.]+)x", out)
    assert headline and int(headline.group(1).replace(",", "")) > 0 and float(headline.group(2)) > 0


def test_time_vector_counts_autoresets():
    row = time_vector("paper-2", 4, 0.05, scale=1.0)  # full-box random actions flip quads within steps
    assert row.resets > 0 and row.agents == 3 and row.formations == 4


def test_torch_rows_time_both_cases_in_fresh_processes_on_the_workqueue_layer():
    import pytest

    from baselines.bench_vector import time_with_and_without_torch, torch_lines

    pytest.importorskip("torch")
    rates = time_with_and_without_torch(0.2, rounds=1)
    assert not isinstance(rates, str), rates
    assert len(rates["with"]) == len(rates["without"]) == 1 and min(rates["with"] + rates["without"]) > 0
    assert set(rates["layer"]) == {"workqueue"}  # formation_env.world's choice, with torch imported first too
    out = "\n".join(torch_lines(0.1, rounds=1))
    assert re.search(r"ratio with/without torch: [\d.]+", out) and "without torch" in out and "with torch" in out
