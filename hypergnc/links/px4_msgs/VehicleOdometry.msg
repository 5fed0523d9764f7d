# px4_msgs/msg/VehicleOdometry (PX4 v1.14 to v1.16): the estimator's odometry, published on /fmu/out/vehicle_odometry.
# Times in microseconds, frames NED (world) and FRD (body); NaN marks a field the estimator does not know.

uint64 timestamp        # [us] when it was published
uint64 timestamp_sample # [us] when the state was sampled

uint8 POSE_FRAME_UNKNOWN = 0
uint8 POSE_FRAME_NED     = 1
uint8 POSE_FRAME_FRD     = 2
uint8 pose_frame

float32[3] position     # [m] in pose_frame
float32[4] q            # w, x, y, z: FRD body -> pose_frame

uint8 VELOCITY_FRAME_UNKNOWN  = 0
uint8 VELOCITY_FRAME_NED      = 1
uint8 VELOCITY_FRAME_FRD      = 2
uint8 VELOCITY_FRAME_BODY_FRD = 3
uint8 velocity_frame

float32[3] velocity          # [m/s] in velocity_frame
float32[3] angular_velocity  # [rad/s] FRD body

float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance

uint8 reset_counter
int8 quality
