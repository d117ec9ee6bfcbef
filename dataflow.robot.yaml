# The dressing session on the real robot: the same graph as dataflow.yaml with the real device
# backends, split over two machines. Start it on each machine with
#   dressflow launch dataflow.robot.yaml --machine baxter-pc    (the PC on Baxter's network)
#   dressflow launch dataflow.robot.yaml --machine whill-pi     (the Raspberry Pi on the WHILL)
# (README: "Running on the robot"). `dressflow validate dataflow.robot.yaml` checks it.
graph: dressing
clock: wall
zenoh:
  mode: peer
  # Each machine's launcher listens on all its interfaces; its nodes connect to it. Every link
  # is QUIC (TLS 1.3) with the graph's certificates (`dressflow keys init dataflow.robot.yaml`, then copy
  # each machine's folder to it), and every session enforces `dressflow policy`.
  listen: [quic/0.0.0.0:7447]
  # Placeholder: the Baxter PC's address as the Pi reaches it. The Pi's launcher links to it,
  # and gossip links the nodes of both machines directly. The PC's launcher sees that this
  # names itself and does not dial it.
  connect: [quic/baxter-pc.local:7447]
  multicast_scouting: false
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    machine: baxter-pc
    inputs:
      command: safety-gate/arm_command
    # With a range sensor: outputs [joint_state, range], and range_topic below.
    outputs: [joint_state]
    params:
      backend: ros1
      # A sensor_msgs/Range topic of a distance sensor the lab mounts between the chair and
      # the robot base, if any: its readings tighten the WHILL bridge's estimate.
      # range_topic: /chair_range
      # The master and this PC's address come from ROS_MASTER_URI and ROS_IP (as Baxter's
      # baxter.sh sets them); ros_master_uri / ros_ip here would override them.
      rate_hz: 100
      command_rate_hz: 50
      command_hold_ms: 200
      speed_ratio: 0.3

  - id: whill-bridge
    operator: whill-bridge
    machine: whill-pi
    inputs:
      command: safety-gate/wheelchair_command
      # With a range sensor on the Baxter bridge:
      # range: baxter-bridge/range
    outputs: [state]
    params:
      backend: serial
      # The WHILL Model CK's RS-232 port through a USB adapter (the user needs `dialout`).
      port: /dev/ttyUSB0
      baud: 38400
      stop_bits: 2
      # Measured before each session, from the chair's front to the robot base (m).
      start_distance_m: 1.0
      # `dressflow whill calibrate --port /dev/ttyUSB0 -o whill-calibration.json` on the Pi,
      # beside this file. Without it the bridge holds the chair.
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

  - id: latent-sampler
    operator: latent-sampler
    machine: baxter-pc
    inputs:
      control: external/control
    outputs: [joint_command, latent]
    params:
      model: models/demo.mrd
      duration_s: 40

  - id: mrd-inferencer
    operator: mrd-inferencer
    machine: baxter-pc
    inputs:
      joints: preprocessor/joint_state
    outputs: [prediction]
    params:
      model: models/demo.mrd
      method: paper

  - id: safety-gate
    operator: safety-gate
    machine: baxter-pc
    inputs:
      joints: preprocessor/joint_state
      prediction: mrd-inferencer/prediction
      arm_command: latent-sampler/joint_command
      wheelchair_state: whill-bridge/state
      control: external/control
      trajectory: latent-sampler/latent
    outputs: [wheelchair_command, arm_command, status]
    params:
      # The chair calibration's worst case (README, "The distance to the robot"): its largest
      # acceleration, smallest braking, largest delay, and speed per unit × (1 + error) × 15
      # (max_forward). These are `whill calibrate`'s stated defaults and 0.005 m/s per unit
      # ± 15 %: put your calibration's figures here.
      accel_mps2: 1.0
      braking_mps2: 0.3
      reaction_ms: 300
      max_speed_mps: 0.08625

  - id: recorder
    operator: recorder
    machine: baxter-pc
    params:
      dir: recordings
