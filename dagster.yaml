# Dagster instance settings. `hms run` / `hms dev` give each profile its own instance made from
# this file, with the storage moved to runs/<profile>/dagster/; plain
# `DAGSTER_HOME=$PWD dagster dev` (or HMS_DAGSTER_HOME=$PWD) uses this file as it is: one shared
# instance under runs/dagster/.
storage:
  sqlite:
    base_dir: runs/dagster/storage
local_artifact_storage:
  module: dagster._core.storage.root
  class: LocalArtifactStorage
  config:
    base_dir: runs/dagster
compute_logs:
  module: dagster._core.storage.local_compute_log_manager
  class: LocalComputeLogManager
  config:
    base_dir: runs/dagster/compute_logs
telemetry:
  enabled: false
nux:
  enabled: false
