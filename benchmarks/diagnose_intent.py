"""How well the scorer's text intent head names an instruction's intent, seen and held-out templates, against
three baselines on the frozen text encoder's sentence embeddings (MiniLM, mean-pooled and normalised) of the
training instructions: the nearest neighbour, a linear classifier, and the nearest intent prototype.

    .venv/bin/python benchmarks/diagnose_intent.py [--checkpoint reranker/checkpoints/default]
        [--data data/pmap_sim] [--seed 0]

Every distinct instruction of a split counts once. The intent (``attributes.intent_name``) is the task family,
and for a push its direction. The head reads the instruction alone, so the image is a blank one.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

SPLITS = ("test", "test_unseen_templates")


def instructions(root: Path, split: str) -> dict[str, tuple[str, str]]:
    """Each distinct instruction of ``split`` -> (its intent, its template id)."""
    from reranker.scorer.attributes import intent_name

    out = {}
    with open(root / split / "meta" / "pmap_episodes.jsonl") as f:
        for line in f:
            m = json.loads(line)
            out.setdefault(m["instruction"], (intent_name(m), m["template_id"]))
    return out


def main() -> None:
    import torch

    from reranker.scorer.encoders import minilm_dir
    from reranker.scorer.model import PMAPScorer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="reranker/checkpoints/default")
    ap.add_argument("--data", type=Path, default=Path("data/pmap_sim"))
    ap.add_argument("--seed", type=int, default=0, help="torch seed of the linear baseline")
    args = ap.parse_args()
    torch.set_grad_enabled(False)
    sc = PMAPScorer.from_checkpoint(args.checkpoint, backend="eager")
    if sc.model.attributes is None or sc.model.attributes.intent is None:
        raise SystemExit(f"{args.checkpoint} has no intent heads (model.attributes.intent)")
    intents = sc.model.cfg.model.attributes.intents
    blank = np.zeros((*sc.image_size, 3), np.uint8)
    train = instructions(args.data, "train")
    splits = {s: instructions(args.data, s) for s in SPLITS}
    print(f"{args.checkpoint}: the text intent head on {args.data}'s distinct instructions")
    print("\n| split | instructions | text head | nearest neighbour | linear | nearest prototype |\n"
          "|---|---|---|---|---|---|")

    # the baselines: sentence embeddings of the training instructions
    from sentence_transformers import SentenceTransformer

    st = SentenceTransformer(str(minilm_dir()), device="cpu", local_files_only=True)

    def embed(texts) -> np.ndarray:
        return st.encode(list(texts), normalize_embeddings=True, convert_to_numpy=True)

    E_tr = embed(train)
    y_tr = np.array([v[0] for v in train.values()])
    classes = sorted(set(y_tr))
    proto = np.stack([E_tr[y_tr == c].mean(0) for c in classes])
    proto /= np.linalg.norm(proto, axis=1, keepdims=True)
    torch.manual_seed(args.seed)
    lin = torch.nn.Linear(E_tr.shape[1], len(classes))
    opt = torch.optim.Adam(lin.parameters(), lr=1e-2, weight_decay=1e-4)
    X, Y = torch.tensor(E_tr), torch.tensor([classes.index(c) for c in y_tr])
    with torch.enable_grad():
        for _ in range(500):
            opt.zero_grad()
            torch.nn.functional.cross_entropy(lin(X), Y).backward()
            opt.step()
    wrong_by_template: dict[str, list] = {}
    for split, rows in splits.items():
        texts = list(rows)
        y = np.array([rows[t][0] for t in texts])
        head = np.array([intents[int(sc.context(blank, t).text_intent.argmax())] for t in texts])
        E = embed(texts)
        nn_pred = y_tr[np.argmax(E @ E_tr.T, axis=1)]
        lin_pred = np.array(classes)[lin(torch.tensor(E)).argmax(1).numpy()]
        proto_pred = np.array(classes)[np.argmax(E @ proto.T, axis=1)]
        n = len(texts)
        cells = [f"{int((p == y).sum())} / {n} ({100 * float((p == y).mean()):.1f}%)"
                 for p in (head, nn_pred, lin_pred, proto_pred)]
        print(f"| {split} | {n} | " + " | ".join(cells) + " |")
        per = defaultdict(list)
        for t, p in zip(texts, head, strict=True):
            per[rows[t][1]].append((t, p, rows[t][0]))
        wrong_by_template[split] = [(tid, v) for tid, v in sorted(per.items()) if any(p != g for _, p, g in v)]
    print("\nTemplates the text head gets wrong at least once (right / all, the commonest mistake, an example):\n")
    print("| split | template | right | mistake | example |\n|---|---|---|---|---|")
    for split, items in wrong_by_template.items():
        for tid, v in items:
            bad = [(t, p, g) for t, p, g in v if p != g]
            (p, g), _ = Counter((p, g) for _, p, g in bad).most_common(1)[0]
            print(f"| {split} | {tid} | {len(v) - len(bad)} / {len(v)} | {g} named {p} | {bad[0][0]} |")


if __name__ == "__main__":
    main()
