import numpy as np
import pytest

from bullet_envs.layout import ObsLayout


def make():
    return ObsLayout((("grip_pos", 3), ("object_pos", 3), ("gripper_state", 2)))


def test_slices_are_laid_end_to_end():
    layout = make()
    assert layout.size == 8
    assert layout.names == ("grip_pos", "object_pos", "gripper_state")
    assert layout.slice("object_pos") == slice(3, 6)
    assert layout.slice("gripper_state") == slice(6, 8)


def test_get_and_split_work_on_batches():
    layout = make()
    obs = np.arange(2 * 8, dtype=np.float32).reshape(2, 8)
    np.testing.assert_array_equal(layout.get(obs, "object_pos"), obs[:, 3:6])
    parts = layout.split(obs)
    np.testing.assert_array_equal(np.concatenate(list(parts.values()), axis=-1), obs)
    with pytest.raises(ValueError, match="last dimension 8"):
        layout.split(obs[:, :7])


def test_indices_concatenate_in_order():
    layout = make()
    np.testing.assert_array_equal(layout.indices(["gripper_state", "grip_pos"]),
                                  [6, 7, 0, 1, 2])


def test_unknown_name_lists_valid_names():
    with pytest.raises(KeyError, match="grip_pos, object_pos, gripper_state"):
        make().slice("ball_pos")


def test_bad_layouts_are_rejected():
    with pytest.raises(ValueError, match="duplicate"):
        ObsLayout((("a", 1), ("a", 2)))
    with pytest.raises(ValueError, match="non-positive"):
        ObsLayout((("a", 0),))
