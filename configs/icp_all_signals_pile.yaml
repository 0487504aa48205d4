# configs/icp_all_signals.yaml without the upright term, for recipes that pile objects at random: the depth
# alignment along the rays, the table contact and the silhouette width (each acts only on boxes within
# 25 degrees of upright; the table contact only within 5 cm of the table).
# Use: selfsrpe evaluate --estimator icp --estimator-config configs/icp_all_signals_pile.yaml
ray_alignment: true
table_contact: true
silhouette_width: [bottle, can]
