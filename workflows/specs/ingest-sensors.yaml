name: ingest-sensors
description: >
  Validate body-worn sensor sessions (*.sensors.parquet: pairwise readings per frame) and
  store each with its readings as the table `sensor_session`.
stages:
  readings:
    stage: validate_sensor_session
    for_each: session
    inputs:
      session: files
