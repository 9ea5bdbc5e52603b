"""The rover-side detector on simulated rover frames (lock-step simulator, seeded): the drone in
front of the rover is found and placed by eq. 5 within a few cm; frames without it give nothing."""

from __future__ import annotations

import pytest
from resight_evals.detection import evaluate


@pytest.mark.slow
def test_detects_drone_in_sim_frames() -> None:
    st = evaluate(
        seed=3,
        distances_m=(1.0, 2.2),
        heights_m=(0.5,),
        laterals_m=(0.0, 0.3),
        frames_per_spot=2,
        negatives=4,
    )
    s = st.summary()
    assert st.positives == 8 and st.out_of_view == 0
    assert s["recall"] >= 0.85
    assert s["precision"] == 1.0
    assert st.neg_detections == 0
    # eq. 5 with the nearest-surface → centre compensation: a few cm, no gross depth bias
    assert s["position_error_m"]["p90"] < 0.06
    assert abs(s["depth_bias_m"]) < 0.035
