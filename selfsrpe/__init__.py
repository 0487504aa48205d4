"""selfsrpe: self-supervised category-level pose and shape estimation (Self-SRPE), its
estimator interface, the baselines, and the NOCS/SPD-exact evaluation.

Import direction: selfsrpe may import simgen (readers, geometry); simgen never imports selfsrpe.
"""

__version__ = "0.1.0"
