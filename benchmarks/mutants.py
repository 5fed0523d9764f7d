"""Mutation check: plant realistic regressions, one at a time, and show the test suite catches each.

    python benchmarks/mutants.py [--only NAME ...] [--json FILE]

Each mutant is a one-line change to the source (a failsafe loosened, a condition dropped, a sign or index wrong)
applied in a scratch copy of the repository (``git worktree`` of HEAD plus the working tree's changes, so the real
checkout and any training that imports it are never touched); the tests named for it run there. A mutant is
*killed* when those tests fail. Exit status 1 if any mutant survives. Figures: name, tests, killed, seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# name: (file, old text, new text, pytest selection, what the regression is)
MUTANTS = {
    "stale_limit_doubled": (
        "hypergnc/runtime/daemon.py",
        "stale_s = self.cfg.stale_periods * self.wall_period_s + 1e-6",
        "stale_s = 2 * self.cfg.stale_periods * self.wall_period_s + 1e-6",
        ["tests/links/test_link_security.py::test_a_backlog_of_states_is_not_fresh"],
        "the daemon flies states twice as old as its stale limit"),
    "watchdog_silent": (
        "hypergnc/runtime/daemon.py",
        "                if self.armed:\n                    self._send(self.zero)\n            else:\n"
        "                self._watchdog_tripped = False",
        "                pass\n            else:\n                self._watchdog_tripped = False",
        ["tests/runtime/test_daemon.py::test_watchdog_forces_all_off_when_the_loop_stalls"],
        "the watchdog notes a stall but sends no all-off"),
    "signature_unchecked": (
        "hypergnc/links/mavlink_signing.py",
        "    return hmac.compare_digest(digest, bytes(msgbuf[-6:])), link_id, timestamp",
        "    return True, link_id, timestamp",
        ["tests/links/test_link_security.py"],
        "MAVLink signatures are computed but not enforced"),
    "can_replay_accepted": (
        "hypergnc/links/can.py",
        "            if counter <= self.counter_floor:",
        "            if counter < 0:",
        ["tests/links/test_link_security.py::test_can_captured_commands_do_not_replay_even_after_a_restart"],
        "CAN ground commands: the counter no longer stops replays within the challenge's window"),
    "peer_moved_by_unsigned": (
        "hypergnc/links/mavlink.py",
        "            if authenticated:\n                self.endpoint.accept_peer(addr)",
        "            if True:\n                self.endpoint.accept_peer(addr)",
        ["tests/links/test_link_attacks.py::test_unsigned_heartbeats_and_states_from_a_stranger_never_take_the_thruster_stream"],
        "with --key an unsigned state moves the MAVLink output peer: a stranger gets the thruster commands"),
    "disarm_throttled": (
        "hypergnc/links/mavlink.py",
        "MAX_COMMANDS_PER_POLL and not stop:",
        "MAX_COMMANDS_PER_POLL:",
        ["tests/links/test_link_security.py::test_a_command_flood_is_throttled"],
        "a DISARM behind a command flood is rate-limited away like any command"),
    "can_disarm_budgeted": (
        "hypergnc/links/can.py",
        "            if frame[0] != CMD_DISARM:",
        "            if True:",
        ["tests/links/test_link_attacks.py::test_an_authenticated_can_disarm_acts_within_one_period_under_an_authenticator_flood"],
        "an authenticator flood spends the verification budget the operator's CAN DISARM needs"),
    "challenge_never_expires": (
        "hypergnc/links/__init__.py",
        "return [n for n, t in recent if arrived - t < 2 * self.period_s]",
        "return [n for n, t in recent]",
        ["tests/links/test_link_attacks.py::test_a_captured_can_command_does_not_act_later"],
        "a captured CAN command acts whenever the attacker replays it, if the loop did not poll meanwhile"),
    "stop_judged_when_read": (
        "hypergnc/links/ros2.py",
        '        if nonce not in self.challenge.valid(arrived, stop=command == "disarm" and not args):',
        "        if nonce not in self.challenge.valid(time.monotonic()):",
        ["tests/links/test_link_attacks.py::test_ros2_a_disarm_sent_during_a_loop_stall_acts"],
        "a ROS 2 DISARM sent during a loop stall is judged when the loop reads it, found expired and dropped"),
    "ros2_junk_queued": (
        "hypergnc/links/ros2.py",
        '            stamped, keep = ("odom", "command"), {"command": self._authentic}',
        '            stamped, keep = ("odom", "command"), {}',
        ["tests/links/test_link_attacks.py::test_ros2_a_junk_command_flood_does_not_evict_the_disarm"],
        "junk on /NS/command is queued beside the authentic commands and pushes the DISARM out"),
    "leftovers_unbudgeted": (
        "hypergnc/links/mavlink.py",
        "            if handled and time.thread_time() > t_end:",
        "            if k and time.thread_time() > t_end:",
        ["tests/links/test_link_attacks.py::test_a_poll_parses_a_batchs_leftovers_within_its_budget"],
        "a recvmmsg batch's leftovers are parsed without a look at the poll's budget"),
    "start_floor_for_new_streams_only": (
        "hypergnc/links/mavlink_signing.py",
        "        if timestamp < self.start:",
        "        if last is None and timestamp < self.start:",
        ["tests/links/test_link_attacks.py::test_a_rolled_back_replay_state_does_not_reopen_replay"],
        "a MAVLink replay state rolled back to an older sealed copy reopens replay of a capture"),
    "lost_replay_state_ignored": (
        "hypergnc/links/mavlink_signing.py",
        "        if self.lost:\n            return (",
        "        if False:\n            return (",
        ["tests/links/test_link_attacks.py::test_a_lost_replay_state_refuses_arm_and_says_why"],
        "a deleted or reset MAVLink replay state arms as if nothing was lost"),
    "idle_not_drained": (
        "hypergnc/runtime/daemon.py",
        "                        if self.transport.wait(deadline - now, self._stop):\n"
        "                            self._take_events()",
        "                        if self._stop.wait(deadline - now):\n                            pass",
        ["tests/links/test_link_attacks.py::test_a_signed_disarm_acts_within_one_period_under_an_empty_datagram_flood"],
        "the loop sleeps between cycles: an empty-datagram flood fills the socket and the DISARM is dropped"),
    "manifest_read_unbounded": (
        "hypergnc/bundle.py",
        '    raw = read_bounded(mpath, MAX_MANIFEST_BYTES, "manifest", BundleError)',
        "    raw = mpath.read_bytes()",
        ["tests/runtime/test_bundle_limits.py::test_a_hostile_bundle_file_is_refused_at_once_not_read[manifest fifo]"],
        "a FIFO as manifest.json hangs the load before the signature is checked"),
    "can_state_aged_by_read_time": (
        "hypergnc/links/can.py",
        "            done = self._asm.add(can_id, seq, vec, arrival_monotonic(t_bus))",
        "            done = self._asm.add(can_id, seq, vec, time.monotonic())",
        ["tests/links/test_link_attacks.py::test_a_can_state_backlog_is_aged_by_bus_arrival_and_old_seqs_are_dropped"],
        "CAN states stamped when the loop reads them: a backlog after a stall flies as fresh"),
    "board_ttl_all_outputs": (
        "hypergnc/hil/can_board.py",
        "            self.expiry_ms[base + i] = now_ms + f.ttl_ms",
        "            self.expiry_ms = [now_ms + f.ttl_ms] * 8",
        ["tests/hil/test_can_board.py::test_board_one_duty_half_does_not_keep_the_other_half_alive"],
        "one duty half renews the time-to-live of all eight outputs"),
    "nonfinite_output_flown": (
        "hypergnc/runtime/policy.py",
        "        if not math.isfinite(np.dot(raw, raw)):",
        "        if False:",
        ["tests/links/test_link_security.py::test_a_bundle_with_an_inf_weight_never_commands_thrust"],
        "a +inf network output is thresholded into an open valve"),
    "beta_mean_swapped": (
        "hypergnc/runtime/policy.py",
        "            np.divide(sp[:n], self._den, out=cmd)",
        "            np.divide(sp[n:], self._den, out=cmd)",
        ["tests/export/test_export_runtime.py"],
        "the runtime's Beta mean uses β instead of α"),
    "inspection_heading_dropped": (
        "hypergnc/tasks/inspection.py",
        "        reached = (d_p < cfg.reach_distance) & (d_h < cfg.reach_angle)",
        "        reached = d_p < cfg.reach_distance",
        ["tests/tasks/test_tasks.py"],
        "an inspection goal counts as reached at any attitude"),
    "spin_angle_off": (
        "hypergnc/sim/rigid_body.py",
        "        half_angle = 0.5 * theta2 * inv_theta",
        "        half_angle = 0.495 * theta2 * inv_theta",
        ["tests/sim/test_sim.py"],
        "the attitude integrator turns 1 % too little per step"),
    "no_force_randomization": (
        "hypergnc/sim/rigid_body.py",
        "        self.ext_force_w[ids] = p[\"ext_force_w\"]",
        "        self.ext_force_w[ids] = 0.0 * p[\"ext_force_w\"]",
        ["tests/sim/test_sim.py::test_randomization_stays_in_range"],
        "domain randomization of the external force returns zeros"),
    "per_task_advantages_unnormalized": (
        "hypergnc/train/balance.py",
        "                    st.advantages[:, block] = (a - a.mean()) / (a.std() + 1e-8)",
        "                    st.advantages[:, block] = a",
        ["tests/train/test_train.py::test_advantages_are_normalized_within_each_task"],
        "per-task advantage normalization silently off"),
    "pcgrad_drops_entropy": (
        "hypergnc/train/pcgrad.py",
        "            per_sample = surrogate + self.value_loss_coef * value_loss - self.entropy_coef * entropy",
        "            per_sample = surrogate + self.value_loss_coef * value_loss",
        ["tests/train/test_train.py::test_pcgrad_with_one_task_is_plain_ppo"],
        "PCGrad's loss loses the entropy bonus"),
    "multicritic_first_head": (
        "hypergnc/train/models.py",
        "        return (values * obs[self.task_group]).sum(-1, keepdim=True)",
        "        return values[:, :1]",
        ["tests/train/test_train.py::test_multicritic_takes_each_sample_from_its_own_tasks_head"],
        "the multi-critic answers every task with task 0's head"),
    "mean_metric_as_final": (
        "hypergnc/envs/multitask.py",
        "                running[m].copy_(running[m] + value if kind == MEAN else value)",
        "                running[m].copy_(value)",
        ["tests/tasks/test_tasks.py::test_metrics_on_a_crafted_trajectory"],
        "trajectory-mean metrics (velocity tracking) report the last step only"),
    "runtime_inspection_heading_dropped": (
        "hypergnc/tasks/info.py",
        "        if np.linalg.norm(np.asarray(gp) - np.asarray(pos)) < tol_m and heading_error(dof, att, ga) < tol_rad"
        ":",
        "        if np.linalg.norm(np.asarray(gp) - np.asarray(pos)) < tol_m:",
        ["tests/runtime/test_observation.py::test_advance_inspection_needs_position_and_heading"],
        "the flight side counts an inspection goal reached at the position with any heading"),
    "hold_goal_follows_the_robot": (
        "hypergnc/runtime/mission.py",
        "        if self.info.hold_here and m.goal_pos_w is None:",
        "        if self.info.hold_here:",
        ["tests/runtime/test_daemon.py::test_daemon_walks_the_phases_fills_the_hold_goal_and_jumps_on_request"],
        "stabilization's hold point drifts with the robot instead of staying where the phase began"),
    "source_clock_ignored": (
        "hypergnc/runtime/daemon.py",
        "        elif self.state.t_src is not None and (now - self.state.t_src) > stale_s:",
        "        elif False:",
        ["tests/runtime/test_daemon.py::test_daemon_rejects_out_of_range_and_source_stale_states"],
        "states measured long ago fly as long as they arrived just now"),
    "board_keeps_outputs_on_a_bad_frame": (
        "hypergnc/hil/can_board.py",
        "        except FrameError:\n            self.rejected += 1\n            self.state = BOARD_REJECTED\n"
        "            self.all_off()",
        "        except FrameError:\n            self.rejected += 1\n            self.state = BOARD_REJECTED",
        ["tests/hil/test_can_board.py::test_structured_board_fuzz_valid_frames_fly_and_any_byte_error_goes_all_off"],
        "the thruster board leaves its valves as they were when a corrupted frame arrives"),
    "beta_entropy_gradient_wrong": (
        "hypergnc/train/models.py",
        "                ga, gb = ga + g_pab * tab, gb + g_pab * tab",
        "                ga, gb = ga, gb + g_pab * tab",
        ["tests/train/test_precision.py::test_closed_form_beta_gradients_match_torch"],
        "the Beta entropy's analytic backward drops a trigamma term"),
    "priority_weight_ignored": (
        "hypergnc/tasks/docking.py",
        '                           w_pos=self.w("pos"), w_att=self.w("att"), w_brake=self.w("brake"))',
        '                           w_pos=self.w("pos"), w_att=1.0, w_brake=self.w("brake"))',
        ["tests/tasks/test_tasks.py::test_priority_rewards_weight_each_term_by_its_dimension"],
        "docking's attitude priority no longer weighs the attitude error"),
    "obstacles_from_the_start": (
        "hypergnc/tasks/obstacles.py",
        "        along = g.uniform(k, m, 1, low=cfg.along_range[0], high=cfg.along_range[1])",
        "        along = g.uniform(k, m, 1, low=0.0, high=cfg.along_range[1])",
        ["tests/tasks/test_tasks.py::test_obstacles_never_cover_the_start_or_the_goal"],
        "obstacles are placed anywhere on the path, on top of the robot's start included"),
    "point_navigation_pays_collisions": (
        "hypergnc/tasks/point_navigation.py",
        '        reward = reward - terms.pop("collision")',
        "        reward = reward",
        ["tests/tasks/test_tasks.py::test_point_navigation_reward_has_no_collision_term_and_fails_beyond_10_m"],
        "point navigation keeps navigation's collision term"),
    "stabilization_forgets_its_hold_point": (
        "hypergnc/tasks/stabilization.py",
        '            "position": cfg.position_weight * torch.exp(-d_p / cfg.pos_scale),',
        '            "position": cfg.position_weight * torch.exp(-d_p / cfg.pos_scale) * 0.0,',
        ["tests/tasks/test_tasks.py::test_stabilization_reward_and_metrics_by_hand"],
        "stabilization's reward no longer pays for holding the start position"),
    "mocap_rate_in_the_world_frame": (
        "hypergnc/runtime/odometry.py",
        "*(q0[0] * q[1:] - q[0] * q0[1:] - np.cross(q0[1:], q[1:]))",
        "*(q0[0] * q[1:] - q[0] * q0[1:] + np.cross(q0[1:], q[1:]))",
        ["tests/links/test_link_security.py::test_6dof_mocap_over_the_link_gives_body_rates_and_world_velocities"],
        "ATT_POS_MOCAP angular velocity from q ⊗ q0* (world frame) instead of q0* ⊗ q (body frame)"),
    "stale_limit_doubled_in_the_harness": (
        "hypergnc/runtime/daemon.py",
        "stale_s = self.cfg.stale_periods * self.wall_period_s + 1e-6",
        "stale_s = 2 * self.cfg.stale_periods * self.wall_period_s + 1e-6",
        ["tests/hil/test_harness.py::test_harness_flies_and_every_fault_ends_safe",
         "tests/hil/test_harness.py::test_harness_delay_goes_safe_on_the_source_clock_and_a_stuck_valve_is_flown_against"],
        "the daemon's stale limit doubled, seen end to end through the HIL harness's time-to-safe"),
    "can_quaternion_hemisphere_dropped": (
        "hypergnc/links/can.py",
        "    q = q / np.linalg.norm(q)\n    if q[0] < 0:\n        q = -q\n",
        "    q = q / np.linalg.norm(q)\n",
        ["tests/links/test_can.py::test_can_6dof_state_keeps_the_rotation_for_any_quaternion_sign"],
        "CAN state frames send the vector part of a w < 0 quaternion, which the receiver rebuilds with w > 0"),
    "task_named_outside_tasks": (
        "hypergnc/cli/options.py",
        "TASK_CHOICE = RegistryChoice(TASKS)",
        'TASK_CHOICE = RegistryChoice({**TASKS, "docking": None})',
        ["tests/test_architecture.py::test_no_file_outside_tasks_names_a_task"],
        "a command copies a task name instead of reading the registry"),
    "flight_tier_imports_torch": (
        "hypergnc/tasks/base.py",
        "from hypergnc._lazy import torch",
        "import torch",
        ["tests/test_architecture.py::test_the_flight_tier_imports_with_torch_blocked"],
        "the task descriptions (and with them the runtime) need torch on the flight computer"),
    "upward_import": (
        "hypergnc/runtime/mission.py",
        "from hypergnc.spec import PolicySpec, validate_embedding",
        "from hypergnc.spec import PolicySpec, validate_embedding\nfrom hypergnc.hil import plant  # noqa: F401",
        ["tests/test_architecture.py::test_imports_point_down_the_layers"],
        "the flight runtime imports the HIL rig"),
    "ros2_quaternion_field_order": (
        "hypergnc/links/ros2_msgs.py",
        "    x: t.float64 = 0.0\n    y: t.float64 = 0.0\n    z: t.float64 = 0.0\n    w: t.float64 = 1.0",
        "    w: t.float64 = 1.0\n    x: t.float64 = 0.0\n    y: t.float64 = 0.0\n    z: t.float64 = 0.0",
        ["tests/links/test_ros2.py::test_cdr_bytes_equal_the_ros2_serializer"],
        "geometry_msgs/Quaternion serialized w first: every ROS 2 node reads a different attitude"),
    "ros2_body_twist_taken_as_world": (
        "hypergnc/links/ros2.py",
        "                        FRAME_WORLD, vel_in_body=True)",
        "                        FRAME_WORLD, vel_in_body=False)",
        ["tests/links/test_ros2.py::test_odometry_becomes_a_world_frame_state_and_bad_samples_are_refused"],
        "nav_msgs/Odometry's twist (body frame, REP 105) flown as a world-frame velocity"),
    "phase_result_last_sample_only": (
        "hypergnc/tasks/info.py",
        "        rows = [self._errors(dof, mission, s) for s in states]",
        "        rows = [self._errors(dof, mission, s) for s in states[-1:]]",
        ["tests/runtime/test_mission.py"],
        "a phase judged by the one sample it ends on: a limit cycle passes or fails by chance"),
    "validated_task_any_embedding": (
        "hypergnc/runtime/mission.py",
        "    if embedding is None:\n        if ts.validated:\n            return None",
        "    if ts.validated:\n        return None\n    if embedding is None:\n        pass",
        ["tests/runtime/test_observation.py::test_unvalidated_tasks_are_refused_unless_forced",
         "tests/links/test_link_security.py::test_a_mission_switch_to_an_unvalidated_task_is_denied"],
        "a validated task flies any embedding sent with it, e.g. docking's values with safe 0.7 (leaves the arena)"),
    "resume_restores_draw_ranges": (
        "hypergnc/envs/multitask.py",
        'ENV_CONFIG_TENSORS = ("emb_low", "emb_high", "priority_ref", "task_index",',
        'ENV_CONFIG_TENSORS = ("task_index",',
        ["tests/train/test_train.py::test_resume_with_a_changed_config_trains_with_the_new_config"],
        "a fine-tune that widens the embedding draws resumes on the checkpoint's old ranges and silently ignores it"),
    "decoy_not_redrawn": (
        "hypergnc/envs/augment.py",
        "            self._draw_decoys(i, local)",
        "            pass",
        ["tests/tasks/test_tasks.py::test_observation_decoy_shows_a_random_attitude_goal_the_reward_ignores"],
        "the decoy attitude goal is drawn once and never per episode: the policy can learn the constant"),
    "init_ignores_checkpoint": (
        "hypergnc/cli/train_run.py",
        "            runner.load(init, fine_tune=True, ckpt=init_ckpt)\n"
        "            if cfg.iterations <= runner.iteration:",
        "            pass\n            if cfg.iterations <= runner.iteration:",
        ["tests/test_cli.py::test_init_fine_tunes_a_checkpoint_with_changed_options"],
        "--init takes the checkpoint's config but trains a fresh network from iteration 0"),
    "float32_tolerance_loose": (
        "hypergnc/export/verify.py",
        "FLOAT32_TOLERANCE = 1e-4",
        "FLOAT32_TOLERANCE = 1e-3",
        ["tests/export/test_export_runtime.py::test_verify_fails_on_wrong_golden"],
        "the ONNX Runtime parity check passes a bundle whose actions are 3e-4 off"),
    "float64_runtime_at_float32_tolerance": (
        "hypergnc/export/verify.py",
        'tol = FLOAT32_TOLERANCE if engine == "onnxruntime" else TOLERANCE',
        "tol = FLOAT32_TOLERANCE",
        ["tests/export/test_export_runtime.py::test_verify_fails_on_wrong_golden"],
        "the float64 NumPy runtime is checked at the float32 engines' looser tolerance"),
    "docking_obstacles_without_attitude": (
        "hypergnc/tasks/docking_obstacles.py",
        'validation=(("e_p", "max", 0.20), ("e_o", "max", 0.20), ("collided", "max", 0.10)),',
        'validation=(("e_p", "max", 0.20), ("collided", "max", 0.10)),',
        ["tests/runtime/test_observation.py::test_unvalidated_tasks_are_refused_unless_forced"],
        "docking with obstacles is validated (and flown) when it reaches the position but not the attitude"),
    "obstacle_free_in_evaluation": (
        "hypergnc/envs/config.py",
        'embedding_override=None, augment=AugmentCfg(), curriculum_steps=0,',
        'embedding_override=None, curriculum_steps=0,',
        ["tests/tasks/test_tasks.py::test_obstacle_free_episodes_show_the_empty_obstacle_slot_in_a_share_of_episodes"],
        "evaluation keeps the training-only obstacle-free episodes (navigation is scored partly without obstacles)"),
    "obstacle_free_every_episode": (
        "hypergnc/envs/augment.py",
        "self.env.tasks[i].field.clear(local[draw < self.free_share[i]])",
        "self.env.tasks[i].field.clear(local)",
        ["tests/tasks/test_tasks.py::test_obstacle_free_episodes_show_the_empty_obstacle_slot_in_a_share_of_episodes"],
        "the obstacle-free share is ignored: every episode of the task loses its obstacles"),
    "inspection_ten_goals": (
        "hypergnc/tasks/inspection.py",
        "num_goals: tuple[int, int] = (6, 9)",
        "num_goals: tuple[int, int] = (6, 10)",
        ["tests/tasks/test_tasks.py::test_inspection_draws_six_to_nine_goals_as_the_authors_code"],
        "inspection read as the table's 6-10 goals, not the authors' randi(6, 10) = 6-9"),
    "evaluation_keeps_spec_goal_count": (
        "hypergnc/envs/config.py",
        "task_cfgs=protocol_task_cfgs(train.task_cfgs), ",
        "",
        ["tests/tasks/test_tasks.py::test_evaluation_draws_the_protocols_goal_count_whatever_the_spec_says"],
        "evaluation takes inspection's goal count from the policy's spec: old bundles fly 6-10 goals in the twin"),
    "probe_flies_the_training_env": (
        "hypergnc/train/runner.py",
        "flown = rollout(types.SimpleNamespace(act=actor), env)",
        "flown = rollout(types.SimpleNamespace(act=actor), self.env)",
        ["tests/train/test_train.py::test_zero_shot_probe_logs_the_compositions_without_changing_the_training"],
        "the zero-shot probe resets and flies the training env: training is no longer that of the run without it"),
    "probe_new_starts_each_time": (
        "hypergnc/train/runner.py",
        "self.cfg.probe_episodes, seed=PROBE_SEED)",
        "self.cfg.probe_episodes, seed=PROBE_SEED + self.iteration)",
        ["tests/train/test_train.py::test_zero_shot_probe_logs_the_compositions_without_changing_the_training"],
        "each probe draws new starts: its curve mixes the policy's change with the episodes' change"),
    "resume_takes_todays_task_defaults": (
        "hypergnc/cli/train_run.py",
        "            cfg.env.task_cfgs = checkpoint_task_cfgs(source)",
        "            cfg.env.task_cfgs = {}",
        ["tests/test_cli.py::test_resume_and_init_keep_the_task_parameters_the_checkpoint_trained_with"],
        "a resumed run takes today's task defaults: a run trained before a default changed cannot be resumed"),
    "dds_batch_take": (
        "hypergnc/links/ros2.py",
        "            got = reader.take(N=1)",
        "            got = reader.take(N=n)",
        ["tests/links/test_link_attacks.py::test_px4_an_undecodable_command_sample_does_not_take_the_disarm_with_it"],
        "DDS samples taken as one batch again: one undecodable sample takes the operator's DISARM with it"),
    "failed_odometry_flown": (
        "hypergnc/runtime/odometry.py",
        "    if odom.quality < 0:",
        "    if odom.quality < -1:",
        ["tests/links/test_link_attacks.py::test_odometry_whose_source_says_it_has_failed_is_not_flown",
         "tests/links/test_link_attacks.py::test_px4_vehicle_odometry_whose_estimator_says_it_has_failed_is_not_flown"],
        "odometry whose quality says it has failed (-1, MAVLink ODOMETRY and PX4's VehicleOdometry) is flown"),
    "px4_failed_odometry_dropped": (
        "hypergnc/links/ros2.py",
        "                        quality=int(msg.quality))",
        "                        quality=0)",
        ["tests/links/test_link_attacks.py::test_px4_vehicle_odometry_whose_estimator_says_it_has_failed_is_not_flown"],
        "the px4 link does not hand VehicleOdometry's quality to the record: a failed estimate is flown"),
    "frozen_stamp_resyncs": (
        "hypergnc/runtime/transport.py",
        "(t_rx - self.last_rx < self.resync_s or (stamp == last and not self.modulo))",
        "(t_rx - self.last_rx < self.resync_s)",
        ["tests/links/test_link_attacks.py::test_a_frozen_stamp_is_not_flown_again_after_the_resync_time"],
        "a frozen stamp (the same sample again) is taken as fresh after every resync time"),
    "run_events_on_the_loop": (
        "hypergnc/cli/flight.py",
        "                    echo=printer.put)",
        "                    echo=click.echo)",
        ["tests/links/test_registry.py::test_run_prints_its_events_off_the_loop_so_a_stuck_stdout_stalls_no_cycle"],
        "`run` prints its events on the loop thread: a stuck stdout holds a control cycle"),
}


def scratch_copy() -> Path:
    """A worktree of HEAD with the working tree's tracked changes applied (untracked files copied)."""
    tmp = Path(tempfile.mkdtemp(prefix="hgnc-mutants-"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f", str(tmp / "repo"), "HEAD"],
                   check=True, capture_output=True)
    repo = tmp / "repo"
    # --binary: a change to a checkpoint or a PNG applies too (a text diff of one does not)
    diff = subprocess.run(["git", "-C", str(ROOT), "diff", "--binary", "HEAD"], check=True,
                          capture_output=True).stdout
    if diff:
        applied = subprocess.run(["git", "-C", str(repo), "apply", "--whitespace=nowarn"], input=diff,
                                 capture_output=True)
        if applied.returncode != 0:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(repo)], capture_output=True)
            shutil.rmtree(tmp, ignore_errors=True)
            raise SystemExit("mutants: the working tree's changes do not apply to a copy of HEAD: "
                             + applied.stderr.decode(errors="replace").strip())
    untracked = subprocess.run(["git", "-C", str(ROOT), "ls-files", "--others", "--exclude-standard"],
                               check=True, capture_output=True, text=True).stdout.split()
    for name in untracked:
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, repo / name)
    return repo


def run(names: list[str]) -> list[dict]:
    repo = scratch_copy()
    env = dict(os.environ, PYTHONPATH=str(repo), HYPERGNC_REQUIRE_ALL="1")
    results = []
    try:
        stale = [f"{name} ({MUTANTS[name][0]})" for name in names
                 if (repo / MUTANTS[name][0]).read_text().count(MUTANTS[name][1]) != 1]
        if stale:  # checked before any test runs: a stale mutant would otherwise stop the check halfway
            raise SystemExit(f"mutants: the text to change is not found exactly once for {', '.join(stale)}")
        for name in names:
            path, old, new, tests, what = MUTANTS[name]
            src = repo / path
            original = src.read_text()
            src.write_text(original.replace(old, new))
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
                                  cwd=repo, env=env, capture_output=True, text=True)
            src.write_text(original)
            failed = [ln.split(" ")[1] for ln in proc.stdout.splitlines() if ln.startswith("FAILED ")]
            r = {"mutant": name, "what": what, "file": path, "tests": tests, "killed": proc.returncode == 1,
                 "killed_by": failed[:3], "seconds": round(time.perf_counter() - t0, 1)}
            if proc.returncode not in (0, 1):
                r["error"] = (proc.stdout + proc.stderr)[-1500:]
            results.append(r)
            status = "killed" if r["killed"] else ("ERROR" if "error" in r else "SURVIVED")
            print(f"{name:34s} {status:8s} {r['seconds']:6.1f} s  {', '.join(r['killed_by']) or '-'}", flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(repo)], capture_output=True)
        shutil.rmtree(repo.parent, ignore_errors=True)
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", choices=list(MUTANTS), help="run only these mutants")
    ap.add_argument("--json", help="write the results as JSON")
    args = ap.parse_args(argv)
    results = run(args.only or list(MUTANTS))
    killed = sum(r["killed"] for r in results)
    print(f"{killed}/{len(results)} mutants killed")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0 if killed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
