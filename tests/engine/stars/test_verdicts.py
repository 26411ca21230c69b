"""The photon-anchor verdicts: spread, 30 %, or a measured, documented cause; never a wider tolerance."""

from __future__ import annotations

import pytest

from engine.stars.anchors import ANCHORS, KNOWN_DIFFERENCES, NEAR_FRACTION, anchor, verdict


def test_verdicts_follow_the_anchor_and_never_widen_the_spread() -> None:
    a = anchor("G2V", "V")
    assert verdict(a, a.sigma_m_s) == ("pass", "within the spread")
    just_out = a.high_m_s * 1.001
    assert verdict(a, just_out)[0] == "near"  # outside the spread is never a pass
    assert verdict(a, a.sigma_m_s * (1 + NEAR_FRACTION) * 1.001)[0] == "fail"  # G2V V: no documented cause
    status, says = verdict(anchor("G2V", "K"), 6.094)  # the engine's G2V K (docs/fidelity.md)
    assert status == "differs" and says.startswith("differs: engine / anchor 2.15") and "linemake" in says
    status, says = verdict(anchor("M4V", "R"), 0.701)  # the on-demand M4V's R (docs/fidelity.md)
    assert status == "differs" and "1.82x with the presets' pseudo-continuum" in says and "adds 1.10x" in says
    assert verdict(anchor("K0V", "K"), 3.100)[0] == "fail"  # measured, not explained: no cause is written


@pytest.mark.parametrize("key", sorted(KNOWN_DIFFERENCES))
def test_every_documented_cause_belongs_to_an_anchor(key: tuple[str, str]) -> None:
    assert any((a.star, a.band) == key for a in ANCHORS)


def test_the_dwarf_sequence_has_anchors_where_rvprec_has_columns() -> None:
    from engine.stars.anchors import BTSETTL_M_S
    from engine.stars.btsettl_columns import SEQUENCE_COLUMNS_M_S

    stars = {a.star for a in ANCHORS}
    assert stars == {"M2V", "G2V", "G8V", "K0V", "K2V", "K5V", "K7V", "M0V", "M4V", "M5V"}  # not F5V, F8V
    k5 = anchor("K5V", "J")
    v1, v3 = BTSETTL_M_S["J"][(4400, 4.5)]
    assert k5.sigma_m_s == pytest.approx((v1 * v3) ** 0.5) and k5.low_m_s <= k5.sigma_m_s <= k5.high_m_s
    assert all(set(col) == set("BVRIZYJHK") for col in SEQUENCE_COLUMNS_M_S.values())
    # the original four columns are untouched by the merge
    assert BTSETTL_M_S["J"][(3600, 5.0)] == (3.140, 3.464) and BTSETTL_M_S["K"][(5800, 4.5)] == (2.843, 2.828)


def test_unsynthesised_bands_are_not_synthesised_by_the_check(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from engine.data.layout import DataDir
    from engine.stars.anchors import preset_photon_limits

    assert preset_photon_limits(DataDir(tmp_path / "data"), "K5V") == {}  # nothing cached: every band absent
    assert not (tmp_path / "data" / "products" / "stars" / "segments").exists()
