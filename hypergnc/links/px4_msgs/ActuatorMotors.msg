# px4_msgs/msg/ActuatorMotors (PX4 v1.14 to v1.16): normalized motor (thruster) commands, taken on
# /fmu/in/actuator_motors in offboard mode with direct actuator control.

uint64 timestamp        # [us] when it was published
uint64 timestamp_sample # [us] when the state this command answers was sampled

uint16 reversible_flags # bit i set: motor i is reversible

uint8 ACTUATOR_FUNCTION_MOTOR1 = 101

uint8 NUM_CONTROLS = 12
float32[12] control     # [-1, 1] normalized thrust; NaN: motor disarmed (stopped)
