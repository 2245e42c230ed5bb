"""The real driver moves the PyBullet twin through a pseudo-terminal (issue 3's 'done when')."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from movemaster.clock import SimulatedClock
from movemaster.driver import MovemasterArm
from sim_twin.controller import VirtualController
from sim_twin.pty_port import PtyPort
from sim_twin.twin import Twin
from sim_twin.twin.arm import TwinBackend


def test_driver_moves_the_twin_over_a_pty():
    clock = SimulatedClock()
    twin = Twin(clock=clock, seed=2)
    ctl = VirtualController(twin.model, backend=TwinBackend(twin), clock=clock)
    with PtyPort(ctl) as port, MovemasterArm(port.path, twin.model) as arm:
        arm.home()
        arm.set_speed(5)
        arm.move_vertical(12.0, -8.0, 10.0)
        arm.move_straight(0.0, 0.0, -30.0)
        assert np.allclose(twin.physical_joints(), arm.joints, atol=0.05)
        assert np.allclose(twin.gripper_position_mm(), arm.model.tool_point(arm.joints), atol=0.5)
        assert arm.where().distance_mm(type(arm.where())(*arm.model.forward(arm.joints))) < 0.2
        # The motions took their trapezoidal time on the shared clock.
        assert clock.now() >= twin.model.move_duration(arm.vertical_delta(12.0, -8.0, 10.0), 5)
    twin.close()


def test_virtual_port_twin_process_serves_the_driver():
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "virtual-port", "--twin"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        with MovemasterArm(path) as arm:
            arm.home()
            arm.move_vertical(-15.0, 5.0, -5.0)
            pose = arm.where()
            x, y, z, _, _ = arm.model.forward(arm.joints)
            assert abs(pose.x - x) < 0.2 and abs(pose.y - y) < 0.2 and abs(pose.z - z) < 0.2
    finally:
        proc.send_signal(2)
        assert proc.wait(timeout=20) == 0
