"""Training of Self-SRPE: pretrain-to-refine (Alg. 1) with our label-free pose/size objective.

Nothing in this package reads ground truth except ``supervised`` (the supervised reference),
which the command line imports only for ``selfsrpe train --supervised``; a test checks the import graph.
"""
