"""The batched rows of ``formation-env bench env`` print every row they promise (figures are not asserted here:
speed is measured by the benchmark itself, on a shared machine)."""

import re

from baselines.bench_vector import run_vector_bench, time_vector


def test_vector_bench_prints_headline_scaling_and_fifty_followers():
    out = run_vector_bench(0.05)
    for name in ("parallel_env paper-5 loop x64", "vector_env paper-5 x1024", "vector_env paper-5 x1 ",
                 "vector_env paper-5 x16", "vector_env paper-5 x256", "vector_env ring-50 x256",
                 "parallel_env ring-50 loop x1", "vector_env ring-50 x64", "load average"):
        assert name in out, name
    headline = re.search(r"headline: paper-5 x 1024: ([\d,]+) agent-steps/s, ([\d.]+)x", out)
    assert headline and int(headline.group(1).replace(",", "")) > 0 and float(headline.group(2)) > 0


def test_time_vector_counts_autoresets():
    row = time_vector("paper-2", 4, 0.05, scale=1.0)  # full-box random actions flip quads within steps
    assert row.resets > 0 and row.agents == 3 and row.formations == 4
