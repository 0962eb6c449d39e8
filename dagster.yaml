# Dagster instance for this repository: `hms dev` / `hms run` set DAGSTER_HOME to the repository
# root so that this file is used. Everything Dagster stores goes under runs/dagster/.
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
