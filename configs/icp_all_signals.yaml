# ICP baseline with every extra signal the shipped network uses: the upright term (configs/icp_upright.yaml),
# the depth alignment along the rays (configs/icp_ray_alignment.yaml), the table contact (upright boxes
# stretched down to the table, z = 0 of camera_to_world; selfsrpe/registration/table_contact.py) and the
# silhouette width of bottles and cans (selfsrpe/registration/silhouette_width.py).
# Use: selfsrpe evaluate --estimator icp --estimator-config configs/icp_all_signals.yaml
upright_weight: 0.5
ray_alignment: true
table_contact: true
silhouette_width: [bottle, can]
