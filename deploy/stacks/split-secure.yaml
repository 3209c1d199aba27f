# split.yaml over TLS with mutual authentication and access control: only the controller (its
# certificate's CN=controller) may publish joint commands. Every machine needs ./certs (relative to
# where `eyehand up` starts) from deploy/zenoh/make-certs.sh; see deploy/README.md:
#   router host:  eyehand up split-secure --host router
#   GPU host:     eyehand up split-secure --host gpu --set router=ROUTER_NAME --set model=PATH
#   arm host:     eyehand up split-secure --host arm --set router=ROUTER_NAME
# ROUTER_NAME must be a name or address written into router.pem (make-certs.sh DIR ROUTER_NAME).
name: split-secure
description: split over TLS (mTLS) with Zenoh access control at the router
vars:
  router: 127.0.0.1
  port: "7447"
  listen: 0.0.0.0
  rig: default
  robot: arm6
  task: stack_blocks
  model: runs/stack_blocks.safetensors
  device: auto
supervise:
  initial_backoff: 0.5
  max_backoff: 10
  max_restarts: 5
  window: 60
services:
  - name: router
    host: router
    run: [router, --zenoh-profile, router-acl, --listen, "tls/${listen}:${port}"]
  - name: reward
    host: gpu
    run: [reward, --model, "${model}", --device, "${device}", --rig, "${rig}",
          --zenoh-profile, client-tls, --connect, "tls/${router}:${port}"]
  - name: robot-sim
    host: arm
    run: [robot-sim, --robot, "${robot}", --task, "${task}", --clock, realtime, --rig, "${rig}",
          --zenoh-profile, client-tls, --connect, "tls/${router}:${port}"]
  - name: camera
    host: arm
    run: [camera, --source, sim, --camera, main, --rig, "${rig}",
          --zenoh-profile, client-tls, --connect, "tls/${router}:${port}"]
  - name: controller
    host: arm
    run: [controller, --robot, "${robot}", --rig, "${rig}",
          --zenoh-profile, controller-tls, --connect, "tls/${router}:${port}"]
