"""The NMPC's degraded rung is reached and reported as such (issue 20: no test reached it, so reporting a degraded
step as "ok" left the whole suite green)."""

import pytest

pytest.importorskip("casadi")

from test_nmpc_robust import _yawed_follower_run  # noqa: E402

from baselines.nmpc import SolverOptions  # noqa: E402


def test_an_unconverged_but_improving_step_is_reported_degraded_never_ok():
    """One line-searched iteration per step and no IPOPT rung, from a 30 deg yaw: the iteration lowers the merit
    below the shifted plan's without converging, so the plan is applied and reported "degraded (...)"."""
    _, stats, _ = _yawed_follower_run(SolverOptions(max_sqp_iterations=1, escalate_ipopt=False), steps=40)
    degraded = [s for s in stats if s["degraded"]]
    assert len(degraded) >= 5, [s["status"] for s in stats]
    for s in degraded:
        assert s["status"].startswith("degraded (not converged after 1 iterations"), s["status"]
        assert s["rung"] == "sqp" and not s["fallback"] and s["merit"] < s["cost_shift"]
    for s in stats:  # an "ok" step is one that passed its rung's check: no reason to report
        if s["status"] == "ok":
            assert not s["degraded"] and s["detail"] == "" and s["rung"] in ("rti", "sqp"), s
        else:
            assert s["detail"], s
    assert stats[-1]["degraded_steps"] == len(degraded)
    assert [s["degraded_steps"] for s in stats] == [sum(t["degraded"] for t in stats[: k + 1])
                                                     for k in range(len(stats))]
