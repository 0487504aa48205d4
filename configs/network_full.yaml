# Self-SRPE checkpoint estimator with the T-step DDPM sampler of Alg. 2
sampler: full
