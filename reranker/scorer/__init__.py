"""The PMAP learned scorer (Kambara & Sugiura): MTF (S4 + transformer) and TCI, encoders, training, evaluation.

Score one decision (one image, one instruction, N candidate trajectories) from a checkpoint::

    from reranker.scorer.model import PMAPScorer

    scorer = PMAPScorer.from_checkpoint("runs/tiny/best")          # validates weights + config
    p = scorer.score(image_uint8_hwc, "pick up the red block", candidates)  # (N,) p(aligned)
    # or, to reuse the image/text side across calls:
    ctx = scorer.context(image_uint8_hwc, "pick up the red block")
    p = scorer.score_with_context(ctx, candidates)

Train on any dataset of samples (``reranker.scorer.data``: image, instruction, trajectory, label)::

    from reranker.scorer.config import load_config
    from reranker.scorer.train import train

    cfg = load_config("configs/scorer/default.yaml")
    result = train(cfg, train_ds, val_ds, "runs/pmap")   # result.best_dir, result.last_dir

Modules: ``config`` (typed configs, ablation switches, YAML), ``s4`` (S4D kernel, convolution,
recurrence reference), ``layers`` (attention with shared-context broadcasting), ``mtf``, ``tci``,
``model`` (``PMAPModel``, ``PMAPScorer``), ``encoders`` (MiniLM / Stella / DINOv2 / CNN, feature cache),
``data``, ``train``, ``evaluate``, ``checkpoint``, ``bench``, ``cli``. Importing this package is cheap;
torch loads with the submodules.
"""
