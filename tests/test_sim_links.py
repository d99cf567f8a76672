"""The simulated links' reads (hil/links.py): copies of what the world published, the fault hooks reported."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from hil.links import SimWorld


def test_latest_is_a_copy_with_its_own_arrays_and_every_field():
    world = SimWorld(start_in_air=True)
    time.sleep(0.05)
    world.stop()  # nothing is published any more
    link = world.flight
    a, b = link.latest(), link.latest()
    assert a is not b and a.position is not b.position and a.velocity is not b.velocity
    published = link._sample
    for f in dataclasses.fields(published):
        x, y = getattr(a, f.name), getattr(published, f.name)
        if isinstance(y, np.ndarray):
            assert np.array_equal(x, y, equal_nan=True) and x is not y
        else:
            assert x == y or (x != x and y != y), f.name
    a.position[0] += 1.0
    a.velocity[1] += 1.0
    a.yaw = 3.0
    c = link.latest()
    assert np.array_equal(c.position, b.position) and np.array_equal(c.velocity, b.velocity) and c.yaw == b.yaw


def test_joint_offset_is_reported_from_the_read_after_it_is_injected_and_not_before():
    world = SimWorld(joints0=(0.1, 0.2, 0.3))
    time.sleep(0.05)
    world.stop()
    arm = world.arm
    first = arm.read()
    assert arm.offset_reported_at is None and np.allclose(first.q, [0.1, 0.2, 0.3], atol=0.01)
    arm.inject_joint_offset([0.0, 0.0, 0.5])
    second = arm.read()
    assert arm.offset_reported_at == second.t and np.array_equal(second.q, first.q + [0.0, 0.0, 0.5])
    arm.clear_faults()
    assert np.array_equal(arm.read().q, first.q) and arm.offset_reported_at == second.t
    arm.joint_offset = np.zeros(3)  # set directly: zero is no offset
    arm.offset_reported_at = None
    arm.read()
    assert arm.offset_reported_at is None
