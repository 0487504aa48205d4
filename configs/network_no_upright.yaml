# Self-SRPE checkpoint estimator without the upright term (the pile recipe: objects lie at random)
upright_weight: 0.0
