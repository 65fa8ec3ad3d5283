"""The narrowing / relocalization policy of a run over a log, fed evidence sequences alone
(:mod:`pfnets.robot.relocalization`)."""

from __future__ import annotations

import numpy as np
import pytest

from pfnets.errors import ConfigError
from pfnets.robot.log_run import LocalizeConfig
from pfnets.robot.relocalization import NARROW_SPREAD, Decision, Relocalization

GATHERED = 0.1  # metres: a position spread under NARROW_SPREAD
SPREAD_OUT = 5.0  # metres: one over it


def _decisions(policy: Relocalization, evidence: list[float | None], spread: float = GATHERED):
    return [policy.step(spread, e) for e in evidence]


def test_steady_evidence_never_fires():
    rng = np.random.default_rng(0)
    evidence = list(-100.0 + rng.normal(0.0, 15.0, 500))
    assert set(_decisions(Relocalization((60.0, 5)), evidence)) == {Decision.KEEP}


def test_five_scans_in_a_row_60_below_the_running_evidence_relocalize():
    policy = Relocalization((60.0, 5))
    decisions = _decisions(policy, [-100.0] * 20 + [-170.0] * 5)
    assert decisions[:24] == [Decision.KEEP] * 24
    assert decisions[24] is Decision.RELOCALIZE


def test_four_low_scans_then_a_good_one_start_the_count_over():
    policy = Relocalization((60.0, 5))
    evidence = [-100.0] * 20 + [-170.0] * 4 + [-100.0] + [-170.0] * 4
    assert set(_decisions(policy, evidence)) == {Decision.KEEP}
    assert policy.low == 4
    assert policy.step(GATHERED, -170.0) is Decision.RELOCALIZE


def test_low_means_more_than_drop_below_and_low_scans_stay_out_of_the_average():
    policy = Relocalization((60.0, 2))
    _decisions(policy, [-100.0])
    assert policy.step(GATHERED, -160.0) is Decision.KEEP  # exactly drop below: not low
    assert policy.low == 0 and policy.average == pytest.approx(-101.2)  # rate 0.02
    average = policy.average
    assert policy.step(GATHERED, -500.0) is Decision.KEEP and policy.low == 1
    assert policy.average == average  # a lost scan does not drag the average down


def test_scans_without_evidence_are_skipped_not_counted():
    policy = Relocalization((60.0, 5))
    evidence: list[float | None] = [-100.0] * 10 + [-170.0] * 3 + [None] * 3 + [-170.0]
    assert set(_decisions(policy, evidence)) == {Decision.KEEP}
    assert policy.low == 4
    assert policy.step(GATHERED, -170.0) is Decision.RELOCALIZE


def test_a_global_start_narrows_once_when_gathered_and_only_then_is_watched():
    policy = Relocalization((60.0, 1), narrowing=True)
    # Spread out: a very low evidence is not watched (nothing to be lost from yet).
    assert _decisions(policy, [-100.0, -1e6, -1e6], SPREAD_OUT) == [Decision.KEEP] * 3
    assert policy.average is None
    # Gathered: narrows once; that scan starts the average.
    assert policy.step(NARROW_SPREAD - 1e-9, -50.0) is Decision.NARROW
    assert policy.average == -50.0
    assert policy.step(GATHERED, -60.0) is Decision.KEEP
    assert policy.step(GATHERED, -200.0) is Decision.RELOCALIZE


def test_after_a_relocalization_the_belief_must_gather_again_with_a_fresh_average():
    policy = Relocalization((60.0, 5))
    _decisions(policy, [-100.0] * 10 + [-170.0] * 5)
    assert policy.narrowing and policy.average is None and policy.low == 0
    assert _decisions(policy, [-1e6] * 10, SPREAD_OUT) == [Decision.KEEP] * 10
    assert policy.step(GATHERED, -300.0) is Decision.NARROW
    assert _decisions(policy, [-300.0] * 20) == [Decision.KEEP] * 20  # the new level
    assert policy.average == -300.0


def test_without_relocalize_it_narrows_but_never_relocalizes():
    policy = Relocalization(None, narrowing=True)
    assert policy.step(SPREAD_OUT, -100.0) is Decision.KEEP
    assert policy.step(GATHERED, -100.0) is Decision.NARROW
    assert set(_decisions(policy, [-100.0] * 5 + [-1e6] * 50)) == {Decision.KEEP}


@pytest.mark.parametrize("bad", [(60.0, 0), (0.0, 5), (-1.0, 5), (60.0, 2.5)])
def test_bad_settings_are_one_line_errors_here_and_in_the_config(bad):
    with pytest.raises(ConfigError, match=r"relocalize: expected \(drop > 0, scans >= 1\)"):
        Relocalization(bad)
    with pytest.raises(ConfigError, match="relocalize"):
        LocalizeConfig(relocalize=bad)


def _fires(policy: Relocalization, evidence) -> list[int]:
    return [t for t, e in enumerate(evidence) if policy.step(0.1, e) is Decision.RELOCALIZE]


def test_a_drop_in_spreads_is_judged_on_the_evidences_own_scale():
    """A learned model's evidence (ACES: mean -4.9, sd 1.2; a 5 m kidnap: -13 to -15)
    stretched 10 times (a larger observation_scale) fires at the same scan: the drop is
    counted in the evidence's running standard deviations, after WARM_UP scans."""
    from pfnets.robot.relocalization import WARM_UP

    rng = np.random.default_rng(0)
    steady = rng.normal(-4.9, 1.2, 200)
    kidnapped = np.concatenate([steady, np.full(10, -14.0), rng.normal(-4.9, 1.2, 50)])
    for stretch in (1.0, 10.0):
        assert _fires(Relocalization((3.0, 3), in_spreads=True), steady * stretch) == []
        fired = _fires(Relocalization((3.0, 3), in_spreads=True), kidnapped * stretch)
        assert fired == [202]
    # In nats (the likelihood field's rule) the same 60-nat drop sees nothing here.
    assert _fires(Relocalization((60.0, 3)), kidnapped) == []
    # Nothing is judged before WARM_UP scans (the spread is not known yet).
    early = np.concatenate([steady[: WARM_UP - 5], np.full(10, -14.0)])
    assert _fires(Relocalization((3.0, 3), in_spreads=True), early) == []
