name: sensors-synth
description: >
  Put simulated body-worn motes on every motion of the dataset and record their pairwise
  readings over the take (per-mote gains, noise, dropout): a sensor session with the motes'
  true positions. `pdbv capture sensors synth` runs it on one motion.
stages:
  sensors:
    stage: simulate_sensor_session
    for_each: motion
    inputs:
      motion: dataset:motion
