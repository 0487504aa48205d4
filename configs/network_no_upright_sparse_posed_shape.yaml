# configs/network_no_upright.yaml (piles) as the shipped network ran it before 2026-12-25: the
# posed shape the 256-point subsample of the prior (see configs/network_sparse_posed_shape.yaml).
upright_weight: 0.0
dense_posed_shape: false
