"""Hardware in the loop: MAVLink and CAN bridges to thruster boards, the simulated plant, and the HIL harness."""
