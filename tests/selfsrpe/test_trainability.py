"""The pieces can learn: a few Adam steps on a fixed batch cut the ε-loss and the pose loss.

Not a training run (that is the trainer's job): a check that the losses are wired to the
parameters the right way round, which a gradient-exists test cannot show.
"""

import torch
from scipy.spatial.transform import Rotation

from selfsrpe.data.batching import InstanceBatch
from selfsrpe.model.hypotheses import chamfer_squared, pose_shapes
from selfsrpe.model.network import SelfSRPE

from model_fixtures import TINY, random_batch


def test_the_epsilon_network_fits_a_fixed_batch():
    torch.manual_seed(0)
    model = SelfSRPE(TINY)
    g = torch.Generator().manual_seed(0)
    priors = torch.rand(4, TINY.prior_points, 3, generator=g) - 0.5
    x0 = priors * torch.tensor([1.2, 0.8, 1.0])  # instances: stretched priors
    t = torch.tensor([5, 30, 60, 90])
    noise = torch.randn(x0.shape, generator=g)
    x_t = model.schedule.q_sample(x0, t, noise)
    opt = torch.optim.Adam(model.denoiser.parameters(), lr=1e-2)
    losses = []
    for _ in range(40):
        loss = (model.epsilon(x_t, t, priors) - noise).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.6 * losses[0], losses


def test_the_pose_branch_fits_the_observed_cloud():
    """The observation is a canonical shape under a random similarity: a pose that fits exists."""
    base = random_batch(dtype=torch.float32, nr=64)
    shape = base.priors * torch.tensor([1.0, 0.5, 0.3])
    rotation = torch.as_tensor(Rotation.random(2, random_state=0).as_matrix(), dtype=torch.float32)
    observed = 0.2 * torch.einsum("kij,knj->kni", rotation, shape) + torch.tensor([0.1, 0.0, 0.7])
    batch = InstanceBatch(observed, base.normals, base.mask, base.priors[:, :TINY.prior_points])
    torch.manual_seed(0)
    model = SelfSRPE(TINY)
    opt = torch.optim.Adam([p for n, p in model.named_parameters()
                            if n.startswith(("encoder", "pose_head", "scale_head"))], lr=1e-2)
    losses = []
    for _ in range(30):
        encoded, centroid, extent = model.encode(batch)
        hyp = model.hypotheses(encoded, centroid, extent)
        posed = pose_shapes(shape, hyp.rotations, hyp.translations, hyp.scales)
        loss = chamfer_squared(posed, batch.points, batch.mask).min(1).values.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.25 * losses[0], losses
