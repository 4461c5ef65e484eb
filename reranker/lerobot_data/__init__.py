"""Scripted-expert demonstrations of ``TabletopPanda`` as a LeRobotDataset, and the commands around it.

``record`` writes the dataset; ``cli`` adds ``reranker lerobot-record`` and ``reranker lerobot-wrap``.
The action representation is stated once, in ``record``'s docstring.
"""
