import copy
import pickle

import numpy as np
import pytest

from bullet_envs.sim import BulletSim, asset_path


def test_each_sim_has_its_own_client_and_close_frees_it():
    a, b = BulletSim(0.002, 20), BulletSim(0.002, 20)
    assert a.client._client != b.client._client
    box = a.p.createMultiBody(1.0, a.p.createCollisionShape(a.p.GEOM_BOX, halfExtents=[0.1] * 3),
                              basePosition=[0, 0, 1])
    a.step()
    assert a.p.getNumBodies() == 1 and b.p.getNumBodies() == 0
    z = a.p.getBasePositionAndOrientation(box)[0][2]
    assert z < 1.0  # fell under gravity for 20 x 2 ms
    a.close()
    assert a.closed
    a.close()  # idempotent
    b.close()


def test_tiny_render_shape():
    sim = BulletSim(0.002, 1, renderer="tiny")
    view, proj = sim.orbit_camera((0, 0, 0), 2.0, 0, -30, 60, 1.5)
    img = sim.render(48, 32, view, proj)
    assert img.shape == (32, 48, 3) and img.dtype == np.uint8
    sim.close()


def test_bad_renderer_and_missing_asset():
    with pytest.raises(ValueError, match="unknown renderer"):
        BulletSim(0.002, 1, renderer="opengl")
    with pytest.raises(FileNotFoundError, match="nope.urdf"):
        asset_path("nope.urdf")


def test_auto_renderer_gives_egl_to_one_live_sim_only():
    first = BulletSim(0.002, 1, renderer="auto")
    if not first.uses_egl:
        first.close()
        pytest.skip("EGL plugin does not load on this machine")
    second = BulletSim(0.002, 1, renderer="auto")
    assert not second.uses_egl  # a second EGL client would crash PyBullet
    with pytest.raises(RuntimeError, match="EGL"):
        BulletSim(0.002, 1, renderer="egl")
    view, proj = second.orbit_camera((0, 0, 0), 2.0, 0, -30, 60, 1.0)
    assert second.render(16, 16, view, proj).shape == (16, 16, 3)
    first.close()
    third = BulletSim(0.002, 1, renderer="auto")
    assert third.uses_egl  # released by close()
    second.close()
    third.close()


def test_closed_sim_raises_and_copies_are_refused():
    a = BulletSim(0.002, 1)
    for attempt in (copy.copy, copy.deepcopy, pickle.dumps):
        with pytest.raises(TypeError, match="BulletSim cannot be copied or pickled"):
            attempt(a)
    a.close()
    b = BulletSim(0.002, 1)  # may get a's freed client id
    view, proj = b.orbit_camera((0, 0, 0), 2.0, 0, -30, 60, 1.0)
    for call in (a.step, lambda: a.render(8, 8, view, proj),
                 lambda: a.load_urdf("playground/ball.urdf")):
        with pytest.raises(RuntimeError, match="closed"):
            call()
    assert b.p.getNumBodies() == 0
    b.close()
