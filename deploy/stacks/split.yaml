# Three machines, every service a client of one Zenoh router (plain TCP; see split-secure.yaml for TLS
# and access control). On each machine, from the repository root:
#   router host:  eyehand up split --host router
#   GPU host:     eyehand up split --host gpu --set router=ROUTER_IP --set model=PATH
#   arm host:     eyehand up split --host arm --set router=ROUTER_IP
# `eyehand up split --host all` runs all three "hosts" on this machine, through the router on loopback.
name: split
description: router host, GPU host (reward), arm host (robot-sim, camera, controller)
vars:
  router: 127.0.0.1        # address of the router host, as the other hosts reach it
  port: "7447"
  listen: 0.0.0.0          # the router's bind address (0.0.0.0: every interface)
  rig: default
  robot: arm6
  task: stack_blocks
  model: runs/stack_blocks.safetensors
  device: auto             # reward: auto (CUDA when present), cuda, cuda:N, cpu
supervise:
  initial_backoff: 0.5
  max_backoff: 10
  max_restarts: 5
  window: 60
services:
  - name: router
    host: router
    run: [router, --listen, "tcp/${listen}:${port}"]
  - name: reward
    host: gpu
    run: [reward, --model, "${model}", --device, "${device}", --rig, "${rig}",
          --zenoh-profile, client, --connect, "tcp/${router}:${port}"]
  - name: robot-sim
    host: arm
    run: [robot-sim, --robot, "${robot}", --task, "${task}", --clock, realtime, --rig, "${rig}",
          --zenoh-profile, client, --connect, "tcp/${router}:${port}"]
  - name: camera
    host: arm
    run: [camera, --source, sim, --camera, main, --rig, "${rig}",
          --zenoh-profile, client, --connect, "tcp/${router}:${port}"]
  - name: controller
    host: arm
    run: [controller, --robot, "${robot}", --rig, "${rig}",
          --zenoh-profile, client, --connect, "tcp/${router}:${port}"]
