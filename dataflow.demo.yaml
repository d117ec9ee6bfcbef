# Teaching dressflow a demonstration, in simulation on one machine (`dressflow demo record`).
# The expert moves the arms (here the simulated demonstrator's hands) while a person drives the
# chair with a teleop device (here a script standing in for the joystick); the recorder
# records it all, and `dressflow train` learns the model from that recording.
# No node commands the arms: the Baxter bridge's `command` input is left unwired, so it never
# advertises a command topic. The chair is driven only through the safety gate.
graph: demonstration
clock: sim
zenoh:
  mode: peer
  listen: [quic/127.0.0.1:7448]
  multicast_scouting: false
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
    params:
      backend: sim
      rate_hz: 100
      # The expert's hands: the synthetic demonstrator's dressing (as `synth-demo --seed 3`).
      sim_demonstrator: {seed: 3, duration_s: 40}

  - id: whill-bridge
    operator: whill-bridge
    inputs:
      command: safety-gate/wheelchair_command
    outputs: [state]
    params:
      backend: sim
      start_distance_m: 1.0

  - id: preprocessor
    operator: preprocessor
    inputs:
      joints: baxter-bridge/joint_state
    outputs: [joint_state]
    params:
      median_window: 5
      rate_hz: 20

  # The person driving the chair. On the robot: `input: joystick` with `device: /dev/input/js0`
  # (hold the dead-man button), or `input: keyboard` with an evdev keyboard device.
  - id: teleop
    operator: teleop
    outputs: [tilt]
    params:
      input: script
      # [graph seconds since start, forward tilt]: the demonstrator's joystick down the torso.
      script: [[21.6, 0], [22.4, 0.9], [23.2, 4.8], [24.0, 5.7], [24.8, 7.0], [25.6, 8.2],
               [26.4, 7.0], [27.2, 5.7], [28.8, 5.7], [29.6, 7.0], [30.4, 8.2], [31.2, 7.0],
               [32.0, 5.7], [33.6, 5.7], [34.4, 7.0], [35.2, 8.2], [36.0, 7.0], [36.8, 4.8],
               [37.6, 0.9], [38.4, 0]]

  # Its clearance, slew, stale-input and e-stop rules hold for the person's commands too.
  - id: safety-gate
    operator: safety-gate
    inputs:
      joints: preprocessor/joint_state
      prediction: teleop/tilt
      wheelchair_state: whill-bridge/state
      control: external/control
    outputs: [wheelchair_command, status]
    params:
      # No trajectory plays during a demonstration: the person decides when the chair moves.
      require_trajectory: false

  - id: recorder
    operator: recorder
    params:
      dir: recordings
