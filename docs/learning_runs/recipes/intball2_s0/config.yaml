recipe: intball2
method: hypergnc
robot: intball2
num_steps_per_env: 16
iterations: 1526
save_interval: 50
seed: 0
curriculum_iterations: 0
random_episode_start: true
probe_interval: 0
probe_episodes: 32
probe_tasks: []
compile_models: true
precision: auto
logger: tensorboard
logger_project: hypergnc
env:
  robot: intball2
  tasks:
  - docking
  - track_velocities
  - inspection
  - navigation_obstacles
  envs_per_task: 1024
  episode_length_s: 60.0
  embedding_sampling: step
  embedding_override: null
  num_next_goals: 2
  num_obstacles_observed: 4
  obstacle_range: 3.0
  curriculum_steps: 24416
  seed: 0
  sim:
    control_dt: 0.2
    physics_dt: 0.016666666666666666
    compile: true
  randomization:
    mass_offset: 0.0
    com_offset: 0.0
    force: 0.0
    torque: 0.0
    thrust_scale: 0.0
    action_noise: 0.0
  robot_reward: null
  task_id_tasks: null
  task_cfgs:
    docking:
      pose_weight: 2.0
      pos_scale: 1.0
      att_scale: 1.0
      lin_vel_weight: -0.08
      lin_vel_range:
      - 0.5
      - 2.0
      ang_vel_weight: -0.08
      ang_vel_range:
      - 0.5
      - 20.0
      boundary_weight: -10.0
      boundary_scale: 1.0
      progress_weight: 1.5
      progress_distance_factor: true
      max_distance: 10.0
      start_distance:
      - 0.5
      - 5.0
      goal_box: 2.0
      pos_tolerance: 0.01
      att_tolerance: 0.08726646259971647
    track_velocities:
      axis_weight: 0.2
      axis_scale: 1.0
      target_sampling: per_axis
      target_lin_vel: null
      target_ang_vel: null
      init_lin_vel: null
      init_ang_vel: null
      identity_start: null
    inspection:
      pose_weight: 0.3
      pos_scale: 0.5
      att_scale: 0.5
      progress_weight: 3.0
      progress_distance_factor: false
      lin_vel_weight: -0.005
      lin_vel_range:
      - 0.5
      - 2.0
      ang_vel_weight: -0.05
      ang_vel_range:
      - 0.5
      - 20.0
      boundary_weight: -10.0
      boundary_scale: 1.0
      goal_bonus: 10.0
      max_distance: 30.0
      reach_distance: 0.1
      reach_angle: 0.15707963267948966
      num_goals:
      - 6
      - 9
      goal_spacing:
      - 1.0
      - 5.0
      start_distance:
      - 0.5
      - 5.0
    navigation_obstacles:
      position_weight: 1.0
      pos_scale: 0.8
      lin_vel_weight: -0.05
      lin_vel_range:
      - 0.5
      - 2.0
      ang_vel_weight: -0.05
      ang_vel_range:
      - 0.5
      - 20.0
      boundary_weight: -10.0
      boundary_scale: 1.0
      collision_weight: -50.0
      max_distance: 10.0
      start_distance:
      - 3.5
      - 5.0
      goal_box: 2.0
      obstacles:
        max_obstacles: null
        min_obstacles: 1
        count_low: null
        radius_range: null
        lateral_offset: 0.6
        along_range:
        - 0.25
        - 0.75
        curriculum: true
      success_steps: null
      success_tolerance: 0.01
      init_lin_vel: null
      init_ang_vel: null
  augment:
    priority_rewards: true
    embedding_active_low: null
    embedding_train_ranges: []
    observation_decoys: []
    obstacle_free_episodes: []
ppo:
  learning_rate: 0.002
  schedule: adaptive
  desired_kl: 0.01
  num_learning_epochs: 5
  num_mini_batches: 4
  clip_param: 0.2
  gamma: 0.99
  lam: 0.95
  value_loss_coef: 1.0
  use_clipped_value_loss: true
  entropy_coef: 0.005
  max_grad_norm: 1.0
  advantage_normalization: task
model:
  actor_hidden:
  - 32
  - 32
  critic_hidden:
  - 256
  - 256
  actor_activation: tanh
  critic_activation: elu
  generator_hidden:
  - 64
  - 64
  generator_activation: elu
  obs_normalization: true
  gaussian_init_std: 0.5
