# Recording a demonstration on the real robot: dataflow.demo.yaml with the real devices, split
# over two machines like dataflow.robot.yaml. On each machine:
#   dressflow demo record dataflow.demo.robot.yaml --machine baxter-pc
#   dressflow launch dataflow.demo.robot.yaml --machine whill-pi
# (README: "Teach it a new demonstration"). The expert squeezes Baxter's cuffs (zero-g) and
# moves the arms; a second person drives the chair with a gamepad, dead-man button held. The
# Baxter bridge's `command` input is left unwired: it advertises no command topic at all.
graph: demonstration
clock: wall
zenoh:
  mode: peer
  listen: [quic/0.0.0.0:7448]
  # Placeholder: the Baxter PC's address as the Pi reaches it.
  connect: [quic/baxter-pc.local:7448]
  multicast_scouting: false
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    machine: baxter-pc
    outputs: [joint_state]
    params:
      backend: ros1
      rate_hz: 100

  - id: whill-bridge
    operator: whill-bridge
    machine: whill-pi
    inputs:
      command: safety-gate/wheelchair_command
    outputs: [state]
    params:
      backend: serial
      port: /dev/ttyUSB0
      baud: 38400
      stop_bits: 2
      # As in dataflow.robot.yaml: measured before the demonstration, and the calibration.
      start_distance_m: 1.0
      calibration: whill-calibration.json

  - id: preprocessor
    operator: preprocessor
    machine: baxter-pc
    inputs:
      joints: baxter-bridge/joint_state
    outputs: [joint_state]
    params:
      median_window: 5
      rate_hz: 20

  # A Linux gamepad on the PC (the user needs the `input` group): left stick forward drives,
  # only while the left shoulder button (the dead-man) is held. Unplugged: the chair stops.
  - id: teleop
    operator: teleop
    machine: baxter-pc
    outputs: [tilt]
    params:
      input: joystick
      device: /dev/input/js0
      axis: 1
      deadman_button: 4
      max_forward: 10

  - id: safety-gate
    operator: safety-gate
    machine: baxter-pc
    inputs:
      joints: preprocessor/joint_state
      prediction: teleop/tilt
      wheelchair_state: whill-bridge/state
      control: external/control
    outputs: [wheelchair_command, status]
    params:
      require_trajectory: false
      # The chair calibration's worst case, as in dataflow.robot.yaml.
      accel_mps2: 1.0
      braking_mps2: 0.3
      reaction_ms: 300
      max_speed_mps: 0.08625

  - id: recorder
    operator: recorder
    machine: baxter-pc
    params:
      dir: recordings
