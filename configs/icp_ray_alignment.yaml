# ICP baseline given the same depth alignment as the shipped network's estimates: after the pick, the
# translation moves along the camera ray so that the raw cloud's depth noise straddles the posed
# prior's facing surface (selfsrpe/registration/ray_alignment.py, IcpConfig.ray_alignment).
# Use: selfsrpe evaluate --estimator icp --estimator-config configs/icp_ray_alignment.yaml
ray_alignment: true
