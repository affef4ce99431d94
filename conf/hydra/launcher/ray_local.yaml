# Hydra's Ray launcher on a Ray instance that it starts (and stops) on this machine, bound to
# 127.0.0.1 only: python -m lanebench +sweep=roi hydra/launcher=ray_local
# For a real cluster use hydra/launcher=ray with hydra.launcher.ray.init.address=ray://HEAD:10001
# (see README "Sweeps at scale").
defaults:
  - ray

ray:
  init:
    address: null
    num_cpus: null
    include_dashboard: false
    _node_ip_address: 127.0.0.1
  remote:
    num_cpus: 1
