# The default dressflow graph: the whole dressing session in simulation on one machine.
# Keys are dressflow/<graph>/<node>/<output>; `dressflow validate` checks this file.
graph: dressing
clock: sim
zenoh:
  mode: peer
  # QUIC (TLS 1.3) with one certificate per process from the graph's own CA, which `launch` creates on
  # first use in .dressflow/keys/dressing/ (git-ignored); `dressflow policy` shows who may do what.
  listen: [quic/127.0.0.1:7447]
  multicast_scouting: false
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    inputs:
      command: safety-gate/arm_command
    outputs: [joint_state]
    params:
      backend: sim
      rate_hz: 100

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

  - id: latent-sampler
    operator: latent-sampler
    inputs:
      control: external/control
    outputs: [joint_command, latent]
    params:
      model: models/demo.mrd
      duration_s: 40

  - id: mrd-inferencer
    operator: mrd-inferencer
    inputs:
      joints: preprocessor/joint_state
    outputs: [prediction]
    params:
      model: models/demo.mrd
      method: paper

  - id: safety-gate
    operator: safety-gate
    inputs:
      joints: preprocessor/joint_state
      prediction: mrd-inferencer/prediction
      arm_command: latent-sampler/joint_command
      wheelchair_state: whill-bridge/state
      control: external/control
      trajectory: latent-sampler/latent
    outputs: [wheelchair_command, arm_command, status]

  - id: recorder
    operator: recorder
    params:
      dir: recordings
