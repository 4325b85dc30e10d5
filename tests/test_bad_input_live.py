"""Bad input on the live path (jaxpush.live.LiveEstimator): late tag frames pass the outlier
gate as frames on time do; wild clocks and a tick loop that stalls are refused or marked,
never passed off as fresh estimates."""

import numpy as np
import pytest

import jaxpush
from jaxpush.live.estimator import LiveEstimator
from helpers import short_log

T, SIZE, DELAY = 90, 20, 3  # ticks, window size, the camera's latency in ticks


@pytest.fixture(scope="module")
def log():
    shape, synthetic = short_log(seed=3, num_pushes=2, push_ticks=30, gap_ticks=15)
    meas = synthetic.measurements[:T]
    params = jaxpush.Params.default(shape)
    pose0 = np.asarray(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))])
    return shape, params, meas, np.asarray(synthetic.truth[:T]), pose0


def _run_live(shape, params, meas, pose0, tag_poses, valid, delay=DELAY, ticks=T):
    """Feed ``meas``'s fingers on time and the tag frames ``tag_poses`` (T, 3) where
    ``valid``, each ``delay`` ticks after its capture tick; the estimates, tick by tick."""
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    t = 50.0 + 0.01 * np.arange(ticks)
    out = []
    for k in range(ticks):
        for f in range(meas.num_fingers):
            live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
        j = k - delay
        if j >= 0 and valid[j]:
            live.push_tag(t[j], tag_poses[j])
        out.append(live.tick(t[k]))
    return out


@pytest.mark.parametrize("offset", [[0.2, 0.0, 0.0], [0.0, 0.0, 1e12]], ids=["0.2 m off", "theta 1e12"])
@pytest.mark.parametrize("frames", [1, 4])
def test_late_outlier_frames_are_gated_like_dropped_frames(log, offset, frames):
    """One to four wild tag frames in a row, arriving three ticks late, leave the estimate
    exactly as if they had been dropped (they were placed unchecked before), and are counted."""
    shape, params, meas, _, pose0 = log
    valid = np.asarray(meas.vision_valid)
    chosen = np.nonzero(valid)[0][8:8 + frames]
    wild = np.asarray(meas.vision_pose).copy()
    wild[chosen] += offset
    gated = _run_live(shape, params, meas, pose0, wild, valid)
    dropped = valid.copy()
    dropped[chosen] = False
    clean = _run_live(shape, params, meas, pose0, np.asarray(meas.vision_pose), dropped)
    np.testing.assert_array_equal(np.stack([e.pose for e in gated]), np.stack([e.pose for e in clean]))
    health = gated[-1].health
    assert health["tag_frames_late_gated"] == frames and health["gated"] == frames
    assert health["relocalisations"] == 0 and health["tag_frames_late_placed"] == clean[-1].health["tag_frames_late_placed"]


def test_an_object_moved_by_hand_and_seen_only_through_late_frames_is_relocalised(log):
    """From tick 40 every frame (all three ticks late) sees the object 8 cm further in x: the
    fifth consistent one relocalises the window, which then follows the frames."""
    shape, params, meas, truth, pose0 = log
    valid = np.asarray(meas.vision_valid)
    moved = np.asarray(meas.vision_pose).copy()
    moved[40:] += [0.08, 0.0, 0.0]
    out = _run_live(shape, params, meas, pose0, moved, valid)
    health = out[-1].health
    assert health["relocalisations"] == 1 and health["tag_frames_late_relocalising"] == 1
    assert health["tag_frames_late_gated"] == 4
    fifth = np.nonzero(valid[40:])[0][4] + 40
    relocalised = next(k for k, e in enumerate(out) if e.health["relocalisations"] == 1)
    assert relocalised == fifth + DELAY  # on the tick the fifth frame arrives
    shifted = truth[-1] + [0.08, 0.0, 0.0]
    assert np.linalg.norm(out[-1].pose[:2] - shifted[:2]) < 0.02
