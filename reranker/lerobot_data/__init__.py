"""Scripted-expert demonstrations of ``TabletopPanda`` as a LeRobotDataset, and the commands around it.

``record`` writes the dataset; ``cli`` adds ``reranker lerobot-record`` and ``reranker lerobot-merge``
(``reranker lerobot-wrap`` is the plugin's: ``lerobot_policy_reranker.cli``). The action representations
are ``policies.lerobot_actions``; the observation layout is ``envs.tabletop.env`` (``low_dim_obs``,
``object_first``).
The action representation is stated once, in ``record``'s docstring.
"""
