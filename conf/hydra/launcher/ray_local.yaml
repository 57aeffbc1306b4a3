# @package hydra.launcher
# hydra/launcher=ray_local: the hydra-ray-launcher plugin (pip install -e ".[ray]") on a Ray
# instance that the launcher starts on this machine and stops at the end of the sweep.
# Only loopback addresses, no dashboard, a small object store; jobs run as Ray tasks with
# one CPU each, so num_cpus is the number of jobs that run at once. See docs/scaleout.md.
# (Named ray_local so it does not shadow the plugin's own hydra/launcher=ray.)
defaults:
  - ray
  - _self_

ray:
  init:
    address: null              # null: start a local instance (a cluster: hydra/launcher=ray + address)
    num_cpus: 2
    include_dashboard: false
    _node_ip_address: 127.0.0.1
    object_store_memory: 78643200  # 75 MiB; esrl jobs pass only their config through Ray
  remote:
    num_cpus: 1
