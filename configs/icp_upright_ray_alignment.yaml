# ICP baseline with both extra signals of the shipped network: the upright term of
# configs/icp_upright.yaml and the depth alignment along the rays of configs/icp_ray_alignment.yaml.
# Use: selfsrpe evaluate --estimator icp --estimator-config configs/icp_upright_ray_alignment.yaml
upright_weight: 0.5
ray_alignment: true
