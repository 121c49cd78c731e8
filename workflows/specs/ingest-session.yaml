name: ingest-session
description: >
  Validate capture-session MCAP files (CRCs, calibrations, image sizes, time stamps, frame
  sets) and store each with its calibration.
stages:
  calibration:
    stage: validate_capture_session
    for_each: session
    inputs:
      session: files
