method: hypergnc
robot: intball2
num_steps_per_env: 16
iterations: 4950
save_interval: 25
seed: 0
curriculum_iterations: 700
random_episode_start: true
compile_models: true
precision: auto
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
  embedding_noise: 0.0
  embedding_override: null
  priority_rewards: true
  embedding_active_low: null
  embedding_train_ranges:
  - navigation_obstacles:att:0:1
  observation_decoys:
  - navigation_obstacles:goal_att:0.25
  obstacle_free_episodes:
  - navigation_obstacles:0.25
  num_next_goals: 2
  num_obstacles_observed: 4
  obstacle_range: 3.0
  curriculum_steps: 11200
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
  head_scaling: none
  modulation_penalty: 0.0
  obs_normalization: true
  gaussian_init_std: 0.5
