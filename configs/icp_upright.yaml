# ICP baseline given the same extra signal as the network's pose objective: hypotheses are ranked by
# the ICP cost plus upright_weight * (1 - y . up), y the NOCS up axis, up the world's z axis from the
# view's camera_to_world (selfsrpe/estimators/icp.py, IcpConfig.upright_weight; unit: the confidence
# unit confidence_scale * s, so the upside-down flip costs 1 unit). Ranking only: the scores are those
# of plain ICP. Use: selfsrpe evaluate --estimator icp --estimator-config configs/icp_upright.yaml
upright_weight: 0.5
