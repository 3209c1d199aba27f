# Everything on this machine: robot-sim, camera, reward and controller as Zenoh peers on loopback
# (the default profile). Start with:  eyehand up local [--set model=PATH]
name: local
description: the whole closed loop on one machine (peers on loopback)
vars:
  rig: default
  robot: arm6
  task: stack_blocks
  model: runs/stack_blocks.safetensors   # a task function from `eyehand train --out ...`
  profile: default
supervise:
  initial_backoff: 0.5
  max_backoff: 10
  max_restarts: 5
  window: 60
services:
  - name: robot-sim
    run: [robot-sim, --robot, "${robot}", --task, "${task}", --clock, realtime, --rig, "${rig}", --zenoh-profile, "${profile}"]
  - name: camera
    run: [camera, --source, sim, --camera, main, --rig, "${rig}", --zenoh-profile, "${profile}"]
  - name: reward
    run: [reward, --model, "${model}", --rig, "${rig}", --zenoh-profile, "${profile}"]
  - name: controller
    run: [controller, --robot, "${robot}", --rig, "${rig}", --zenoh-profile, "${profile}"]
