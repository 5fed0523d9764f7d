import math

import numpy as np
import pytest

from hypergnc.robots import ROBOTS, RobotCfg, RobotError, load_robot


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_robot_is_controllable_with_nonnegative_thrust(name):
    robot = load_robot(name)
    assert robot.uncontrollable_directions() == []
    alloc = robot.allocation_matrix()
    assert alloc.shape == (robot.wrench_dim, 8)
    null = robot.positive_null_vector()
    assert (null > 0).all() and np.allclose(alloc @ null, 0.0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_allocate_reaches_every_axis(name):
    robot = load_robot(name)
    alloc = robot.allocation_matrix()
    for k in range(robot.wrench_dim):
        for sign in (1.0, -1.0):
            wrench = np.zeros(robot.wrench_dim)
            wrench[k] = 0.05 * sign
            thrust = robot.allocate(wrench)
            assert (thrust >= -1e-12).all()
            np.testing.assert_allclose(alloc @ thrust, wrench, atol=1e-12)


def test_floating_platform_allocation_by_hand():
    alloc = load_robot("floating_platform").allocation_matrix()
    # Thruster 0: anchor at 45 deg, pointing at 135 deg -> force (-sqrt2/2, sqrt2/2), torque +0.31 N m per N.
    np.testing.assert_allclose(alloc[:, 0], [-math.sqrt(0.5), math.sqrt(0.5), 0.31], atol=1e-12)
    np.testing.assert_allclose(np.abs(alloc[2]), 0.31, atol=1e-12)


def test_intball2_opposite_corners_make_a_pure_torque():
    robot = load_robot("intball2")
    alloc = robot.allocation_matrix()
    wrench = alloc[:, 0] + alloc[:, 7]  # corners (+,+,+) and (-,-,-), polarity +1 / -1
    np.testing.assert_allclose(wrench[:3], 0.0, atol=1e-12)
    direction = np.array(robot.thruster_dir_b[0])
    np.testing.assert_allclose(wrench[3:], 2 * 0.078 * direction, atol=1e-12)


def test_uncontrollable_robot_names_the_direction():
    fp = load_robot("floating_platform")
    # Keep only the counter-clockwise thruster of each anchor: no thrust can make a negative torque.
    keep = [0, 2, 4, 6]
    broken = RobotCfg(
        name="broken", dof=3, mass=fp.mass, inertia=fp.inertia, radius=fp.radius,
        thruster_pos_b=tuple(fp.thruster_pos_b[i] for i in keep),
        thruster_dir_b=tuple(fp.thruster_dir_b[i] for i in keep),
        max_thrust=1.0, action_type="binary",
    )
    with pytest.raises(RobotError, match="-Tz"):
        broken.check_controllable()


def test_unknown_robot_and_bad_description():
    with pytest.raises(RobotError, match="unknown robot 'nope'"):
        load_robot("nope")
    with pytest.raises(RobotError, match="not unit length"):
        RobotCfg(name="x", dof=3, mass=1, inertia=(1,), radius=0.1, thruster_pos_b=((0, 0),),
                 thruster_dir_b=((2, 0),), max_thrust=1, action_type="binary")
