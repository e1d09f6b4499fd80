"""Learning (docs/architecture.md section 8): observations, agent and environment networks,
training.

- :mod:`sjrl.learn.obs` builds the per-agent 7x11x11 local views, the candidate
  heuristic features of the skip connections, candidate / action masks and the
  neighbour lists of the communication module and the reward sharing, for all agents at
  once with array operations (numpy only).
- :mod:`sjrl.learn.networks` holds the torch modules: ``AgentNet`` (CNN, communication,
  skip connections, masked logits over the 5 candidate vertices, or over the 4 primitive
  actions for the NACS ablation), ``CriticNet`` (one value per agent) and ``GuidanceNet``
  (the environment policy: a 5-layer CNN giving a squashed Gaussian over edge costs).

Import :mod:`sjrl.learn.networks` explicitly: it needs torch, the rest of ``sjrl`` does not.
"""
