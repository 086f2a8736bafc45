"""``formation-env bench torchrl`` prints, per batch size, a default-gc row and a gc.freeze() row, each with its ratio
and target verdict (figures are not asserted here: speed is measured by the benchmark itself, on a shared machine)."""

import gc
import re

import pytest

pytest.importorskip("torch")
pytest.importorskip("torchrl")

from baselines.bench_torchrl import run_torchrl_bench, time_both_gc_modes  # noqa: E402

ROW = re.compile(r"^paper-2 +(\d+) (default|gc\.freeze\(\)) +([\d,]+) +([\d,]+) +([\d,]+) +([\d.]+)% +(\d+)% "
                 r"(met|NOT met)$")


def test_default_rows_run_unfrozen_then_frozen_rows_and_the_freeze_is_undone():
    pairs = time_both_gc_modes("paper-2", (1, 4), 0.02, rounds=1)
    assert [(p.num_envs, p.gc_mode) for p in pairs] == [(1, "default"), (4, "default"), (1, "gc.freeze()"),
                                                        (4, "gc.freeze()")]
    assert [p.frozen > 0 for p in pairs] == [False, False, True, True]
    assert all(p.vector_steps > 0 and p.torchrl_steps > 0 and p.floor_steps > 0 for p in pairs)
    assert gc.get_freeze_count() == 0


def test_a_frozen_process_is_refused():
    gc.freeze()
    try:
        with pytest.raises(RuntimeError, match="gc.freeze"):
            time_both_gc_modes("paper-2", (1,), 0.02, rounds=1)
    finally:
        gc.unfreeze()


def test_table_labels_both_gc_rows_with_ratio_and_verdict():
    out = run_torchrl_bench(0.02, sizes=(1, 1024), rounds=1)
    rows = [m.groups() for m in map(ROW.match, out.splitlines()) if m]
    assert [(int(r[0]), r[1]) for r in rows] == [(1, "default"), (1024, "default"), (1, "gc.freeze()"),
                                                 (1024, "gc.freeze()")]
    for e, _, vector, torchrl, _, ratio, target, verdict in rows:
        assert int(target) == {"1": 25, "1024": 50}[e]
        share = int(torchrl.replace(",", "")) / int(vector.replace(",", ""))
        assert abs(100 * share - float(ratio)) < 0.1  # the printed ratio is torchrl / vector_env of its row
        if abs(float(ratio) - int(target)) > 0.05:  # the verdict uses the unrounded ratio
            assert (verdict == "met") == (float(ratio) > int(target))
    assert "NOT the default" in out and "load average at start" in out and gc.get_freeze_count() == 0
