sampler: full
upright_weight: 0.0
