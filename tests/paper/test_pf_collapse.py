"""The pf's ANEES in the quick Monte-Carlo study is a number, not 1e9 or 1e20 (issue 23).

A prior that misses the landmark (the "near" setting: 3x too near) leaves all the weight
on one particle; resampling copies it and the cloud, and its covariance, collapse (an
eigenvalue of 1e-25 m^2), so one landmark's NEES was 1e20. Such a landmark is now
flagged diverged by the pf itself, and ANEES is taken over the others.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ratkf_cli.cli.paper import QUICK
from ratkf_cli.estimation.records import STATUS_DIVERGED
from ratkf_cli.paper import montecarlo as mc

#: ``ratkf paper --quick``'s study, pf only
CFG = dataclasses.replace(QUICK, methods=("pf",))


@pytest.fixture(scope="module")
def groups() -> list[mc._Group]:
    return mc.make_groups(CFG, np.random.default_rng(CFG.seed))


@pytest.mark.parametrize(("setting", "limit"), [("far", 1e3), ("near", 1e5)])
def test_pf_anees_of_the_quick_study_is_not_dominated_by_a_collapse(
    groups: list[mc._Group], setting: str, limit: float
) -> None:
    score = mc.run_setting("pf", setting, groups, CFG)
    assert np.isfinite(score.anees) and score.anees < limit, score
    assert score.diverged < score.landmarks  # not everything thrown away


def test_a_collapsed_particle_cloud_is_flagged_diverged(groups: list[mc._Group]) -> None:
    """No landmark left undiverged has a spread far below one pixel's worth."""
    from ratkf_cli.estimation import FilterParams, make_filter

    diverged, narrowest = 0, []
    for g in groups:
        d0 = mc.SETTINGS["near"] * g.depth
        params = FilterParams(
            init_depth_m=d0, init_depth_sigma_m=d0 / 2, pf_particles=CFG.pf_particles
        )
        bank = make_filter("pf", params)
        ids = np.arange(g.points.shape[0], dtype=np.uint64)
        bank.initialize(ids, g.z[0], g.z[0], mc.K_SIM, g.poses[0])
        for k in range(1, len(g.poses)):
            bank.update(ids, g.z[k], mc.K_SIM, g.poses[k])
        tab = bank.table(ids)
        alive = tab.status != STATUS_DIVERGED
        diverged += int((~alive).sum())
        narrowest.extend(np.linalg.eigvalsh(tab.covariances[alive])[:, 0])
    assert diverged > 0 and narrowest
    assert min(narrowest) > 1e-12  # m^2; collapsed clouds reached 1e-25
