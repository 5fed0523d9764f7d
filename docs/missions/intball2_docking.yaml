# Int-Ball2: two docking phases (the tasks this policy has learned). Goals in metres (world frame), attitudes as
# quaternions w, x, y, z.
phases:
  - {task: docking, goal: [0.8, 0.4, -0.3], goal_att: [1, 0, 0, 0], duration_s: 40}
  - {task: docking, goal: [0.0, 0.0, 0.0], goal_att: [0.9239, 0, 0, 0.3827], duration_s: 40}
