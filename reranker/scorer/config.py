"""Typed configs of the PMAP scorer (model, encoders, data, training) and their YAML loading.

The defaults are the paper's settings (Table 1: M = 2, N = 4, d' = 512, Adam(0.9, 0.98), lr 1e-5,
batch 64, 50 epochs). Every ablation of Tables 3-5 is a config value, not a code edit:

=================================== ==========================================================
paper                               config
=================================== ==========================================================
Table 3 (i)   S4 + transformer      ``model.mtf.use_s4: true,  model.mtf.use_transformer: true``
Table 3 (ii)  S4 only               ``model.mtf.use_s4: true,  model.mtf.use_transformer: false``
Table 3 (iii) transformer only      ``model.mtf.use_s4: false, model.mtf.use_transformer: true``
Table 3 (iv)  fully connected       ``model.mtf.use_s4: false, model.mtf.use_transformer: false``
Table 4 (ii)  no trj-img attention  ``model.tci.traj_image_cross_attention: false``
Table 5 (i)   (txt,img),(trj,it)    ``model.tci.ordering: txt-img/trj-it``
Table 5 (ii)  (trj,txt),(img,it)    ``model.tci.ordering: trj-txt/img-it``
Table 5 (iii) (trj,img),(txt,it)    ``model.tci.ordering: trj-img/txt-it`` (default)
=================================== ==========================================================

A YAML file may name a ``base:`` file (relative to itself) whose values it overrides, so an ablation
config is a few lines on top of ``configs/scorer/default.yaml``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from reranker import config_io
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.resources import config_path
from reranker.scorer.lexicon import check_lexicon
from reranker.trajectory import J

S4_INITS = ("s4d-lin", "s4d-inv")
TCI_ORDERINGS = ("trj-img/txt-it", "txt-img/trj-it", "trj-txt/img-it")
TEXT_ENCODERS = ("minilm", "stella", "sentence-transformers", "hash")
IMAGE_ENCODERS = ("cnn", "dinov2")
CONV_MODES = ("auto", "toeplitz", "fft")
LR_SCHEDULES = ("constant", "cosine")
TEXT_COLOURS = ("learned", "words")
TEXT_CATEGORIES = ("learned", "words")
GLIMPSE_COLOURS = ("cnn", "pixels")
HEAD_GRADIENTS = ("joint", "own")
GLIMPSE_TARGETS = ("nearest", "footprint")  # AttributeConfig.glimpse_targets
# AttributeConfig.intents: what an instruction asks the arm to do, as the tabletop tasks name it: the task family,
# and a push's direction with it (metadata "task_family" and "direction"; attributes.intent_name)
INTENTS = ("pick_up", "pick_place", "move_near", "push_left", "push_right", "push_forward", "push_back")
# The catalogue's nouns for each category (envs/tabletop/catalogue.py): what ``text_category: words`` matches.
CATEGORY_WORDS = {"block": ("block",), "can": ("can",), "bottle": ("bottle",),
                  "fruit": ("fruit", "apple", "orange", "lime"), "receptacle": ("bowl", "plate", "tray")}


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise InvalidInputError(msg)


# --- model -----------------------------------------------------------------------------------------


@dataclass
class S4Config:
    """The S4 module of MTF: ``n_blocks`` (N) S4D blocks over the J trajectory channels."""

    n_blocks: int = 4  # N (Table 1)
    d_state: int = 64  # H: real state size per channel (H/2 complex-conjugate modes)
    init: str = "s4d-lin"  # S4D-Lin (A_n = -1/2 + i pi n) or S4D-Inv
    dt_min: float = 1e-3  # log-uniform range of the learned step Delta
    dt_max: float = 1e-1
    d_channels: int | None = None  # None: the J trajectory channels themselves (the paper's Eq. 6)
    conv_mode: str = "auto"  # toeplitz GEMM for T <= toeplitz_max_len, FFT beyond
    toeplitz_max_len: int = 256

    def __post_init__(self) -> None:
        _check(self.n_blocks >= 1, f"s4.n_blocks must be >= 1; got {self.n_blocks}")
        _check(self.d_state >= 2 and self.d_state % 2 == 0, f"s4.d_state must be even >= 2; got {self.d_state}")
        _check(self.init in S4_INITS, f"s4.init must be one of {S4_INITS}; got {self.init!r}")
        _check(0 < self.dt_min <= self.dt_max, f"s4 needs 0 < dt_min <= dt_max; got {self.dt_min}, {self.dt_max}")
        _check(self.d_channels is None or self.d_channels >= 1, f"s4.d_channels must be >= 1; got {self.d_channels}")
        _check(self.conv_mode in CONV_MODES, f"s4.conv_mode must be one of {CONV_MODES}; got {self.conv_mode!r}")


@dataclass
class WorkspaceConfig:
    """Not in the paper: two more input channels per waypoint beside the J normalised ones, how far the TCP is
    below the table top and how far it is (horizontally) beyond the arm's reach, in units of ``scale_m``, both 0
    inside the workspace. The robot's base frame: the table top at ``table_z_m``, the reach ``reach_m`` from the
    base's z axis (the Panda's 0.855 m, ``policies.failure_modes.BASE_REACH``). Another robot or table is a config
    change. Off: the paper's J channels alone."""

    enabled: bool = False
    table_z_m: float = 0.0
    reach_m: float = 0.855
    scale_m: float = 0.02

    def __post_init__(self) -> None:
        _check(self.reach_m > 0, f"mtf.workspace.reach_m must be > 0 [m]; got {self.reach_m}")
        _check(self.scale_m > 0, f"mtf.workspace.scale_m must be > 0 [m]; got {self.scale_m}")


@dataclass
class MTFConfig:
    """Multi-Level Trajectory Fusion: S4 over the whole trajectory, a transformer over sub-trajectories."""

    use_s4: bool = True
    use_transformer: bool = True
    n_layers: int = 2  # M (Table 1)
    segment_length: int = 16  # L: waypoints per sub-trajectory token
    s4: S4Config = field(default_factory=S4Config)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)

    def __post_init__(self) -> None:
        _check(self.n_layers >= 1, f"mtf.n_layers must be >= 1; got {self.n_layers}")
        _check(self.segment_length >= 1, f"mtf.segment_length must be >= 1; got {self.segment_length}")

    @property
    def n_channels(self) -> int:
        """MTF's input channels per waypoint: J, plus the two workspace channels when they are on."""
        return J + (2 if self.workspace.enabled else 0)


@dataclass
class TCIConfig:
    """Trimodal Cross-Integration: two transformer decoders and a linear classifier."""

    traj_image_cross_attention: bool = True  # Table 4: Eq. 8 on/off
    ordering: str = "trj-img/txt-it"  # Table 5: (queries, keys) of Eq. 8 / Eq. 9
    decoder_self_attention: bool = True  # a decoder layer's self-attention over its queries

    def __post_init__(self) -> None:
        _check(self.ordering in TCI_ORDERINGS, f"tci.ordering must be one of {TCI_ORDERINGS}; got {self.ordering!r}")
        _check(
            self.traj_image_cross_attention or self.ordering == TCI_ORDERINGS[0],
            "tci.traj_image_cross_attention: false (Table 4) is defined for the default ordering "
            f"{TCI_ORDERINGS[0]!r} only; got ordering {self.ordering!r}",
        )


@dataclass
class EncoderConfig:
    """Which text and image encoders produce ``h_txt`` and ``h_img`` (see ``encoders.py``)."""

    text: str = "minilm"  # minilm (offline default), stella, sentence-transformers, hash (tests)
    text_path: str | None = None  # local directory or HF-cache repo id (stella, sentence-transformers)
    max_text_tokens: int = 32
    image: str = "cnn"  # cnn (trained with the scorer, offline default) or dinov2 (frozen)
    image_path: str | None = None  # dinov2: local directory or HF-cache repo id
    image_size: tuple[int, int] = (224, 224)  # (H, W) of the uint8 RGB HWC input image
    cnn_channels: tuple[int, ...] = (32, 64, 128, 256)  # one stride-2 conv per entry
    hash_dim: int = 64  # the "hash" test text encoder's width
    cache_dir: str | None = None  # disk cache of frozen encoders' features; None: memory only
    # An object lexicon: how an object's name is written before the text encoder reads it ("7up can" ->
    # "green 7up can"). A name such as "7up" says nothing about how the object looks to a text encoder
    # without vision-language pretraining; the deployment that knows its objects says it here, and a new
    # object is a new entry, not a retraining (``lexicon.py``). Empty: the instruction as written.
    lexicon: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.lexicon = check_lexicon(self.lexicon, where="encoders.lexicon")
        self.image_size = tuple(int(s) for s in self.image_size)  # type: ignore[assignment]
        self.cnn_channels = tuple(int(c) for c in self.cnn_channels)
        if self.text not in TEXT_ENCODERS:
            raise UnknownNameError(f"encoders.text must be one of {TEXT_ENCODERS}; got {self.text!r}")
        if self.image not in IMAGE_ENCODERS:
            raise UnknownNameError(f"encoders.image must be one of {IMAGE_ENCODERS}; got {self.image!r}")
        _check(
            len(self.image_size) == 2 and min(self.image_size) >= 8,
            f"encoders.image_size must be (H, W) >= 8; got {self.image_size}",
        )
        _check(self.max_text_tokens >= 2, f"encoders.max_text_tokens must be >= 2; got {self.max_text_tokens}")
        stride = 2 ** len(self.cnn_channels)
        _check(
            self.image != "cnn" or all(s % stride == 0 for s in self.image_size),
            f"encoders.image_size {self.image_size} must be divisible by 2**len(cnn_channels) = {stride}",
        )
        _check(
            self.text not in ("stella", "sentence-transformers") or self.text_path is not None,
            f"encoders.text={self.text!r} needs encoders.text_path (a local directory or a cached repo id)",
        )
        _check(
            self.image != "dinov2" or self.image_path is not None,
            "encoders.image='dinov2' needs encoders.image_path (a local directory or a cached repo id)",
        )


@dataclass
class CameraConfig:
    """A fixed pinhole camera, pose known in the robot base frame (MuJoCo's camera model, ``camera.py``).

    The defaults are ``TabletopPanda-v0``'s egocentric head camera (``envs/tabletop/scene.py``: HEAD_POS,
    HEAD_TARGET, HEAD_FOVY). Another robot or camera is a config change."""

    pos: tuple[float, float, float] = (0.05, 0.55, 1.00)  # [m] base frame
    target: tuple[float, float, float] = (0.55, -0.05, 0.0)  # [m] the point it looks at
    fovy_deg: float = 55.0  # vertical field of view [deg]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)  # the world direction that is "up" in the image

    def __post_init__(self) -> None:
        self.pos = tuple(float(v) for v in self.pos)  # type: ignore[assignment]
        self.target = tuple(float(v) for v in self.target)  # type: ignore[assignment]
        self.up = tuple(float(v) for v in self.up)  # type: ignore[assignment]
        _check(len(self.pos) == 3 and len(self.target) == 3 and len(self.up) == 3,
               f"camera.pos, target and up must be 3 floats each; got {self.pos}, {self.target}, {self.up}")
        f = [t - p for t, p in zip(self.target, self.pos, strict=True)]
        cross = (f[1] * self.up[2] - f[2] * self.up[1], f[2] * self.up[0] - f[0] * self.up[2],
                 f[0] * self.up[1] - f[1] * self.up[0])
        _check(sum(c * c for c in cross) > 1e-12,
               f"camera.up {self.up} must not be parallel to the viewing direction {tuple(f)}")
        _check(0.0 < self.fovy_deg < 180.0, f"camera.fovy_deg must be in (0, 180); got {self.fovy_deg}")


GLIMPSE_KEYFRAMES = ("grasp", "release", "end")  # the default glimpses
KEYFRAME_NAMES = ("grasp", "contact", "release", "end")  # every keyframe glimpse.py knows


@dataclass
class GlimpseConfig:
    """Glimpses (``glimpse.py``; not in the paper): the scorer looks where the trajectory goes.

    The waypoints where the gripper closes (``grasp``) and opens again (``release``), and the last one
    (``end``), are projected with ``camera`` into the full-resolution input image; a ``crop_frac`` x
    ``crop_frac`` window (of the image height) around each is resampled to ``patch_px`` pixels, encoded by
    a small CNN and added as a token on the trajectory side, next to MTF's sub-trajectory tokens, before
    Eq. 8. The scorer then takes images of ``source_size`` and resizes them itself to
    ``encoders.image_size`` for the image encoder."""

    enabled: bool = False
    keyframes: tuple[str, ...] = GLIMPSE_KEYFRAMES
    source_size: tuple[int, int] = (224, 224)  # (H, W) of the input image the crops are cut from
    crop_frac: float = 0.15  # window side / image height (0.15: 34 px of a 224-px image, ~16 cm on the table)
    patch_px: int = 24  # the window is resampled to patch_px x patch_px pixels
    channels: tuple[int, ...] = (32, 64, 128)  # the glimpse CNN: one stride-2 3x3 conv per entry
    gripper_threshold: float = 0.5  # a gripper command at or above this is "closed"
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        self.keyframes = tuple(str(k) for k in self.keyframes)  # type: ignore[assignment]
        self.source_size = tuple(int(s) for s in self.source_size)  # type: ignore[assignment]
        self.channels = tuple(int(c) for c in self.channels)  # type: ignore[assignment]
        bad = sorted(set(self.keyframes) - set(KEYFRAME_NAMES))
        if bad or not self.keyframes or len(set(self.keyframes)) != len(self.keyframes):
            raise UnknownNameError(f"glimpse.keyframes must be distinct names from {KEYFRAME_NAMES}; "
                                   f"got {list(self.keyframes)}")
        _check(len(self.source_size) == 2 and min(self.source_size) >= 8,
               f"glimpse.source_size must be (H, W) >= 8; got {self.source_size}")
        _check(0.0 < self.crop_frac <= 1.0, f"glimpse.crop_frac must be in (0, 1]; got {self.crop_frac}")
        _check(self.patch_px >= 4 and bool(self.channels) and min(self.channels) >= 1,
               f"glimpse.patch_px must be >= 4 and channels non-empty; got {self.patch_px}, {self.channels}")
        _check(0.0 < self.gripper_threshold < 1.0,
               f"glimpse.gripper_threshold must be in (0, 1); got {self.gripper_threshold}")


@dataclass
class AttributeConfig:
    """Attribute heads (``attributes.py``; not in the paper; needs ``glimpse``): what each glimpse shows and
    what the instruction asks for, in named attributes, and how well they agree.

    Two heads read every glimpse token and name the colour and the category of the object under it (or
    none); two learned queries over the instruction's tokens find its target and its reference, whose colour
    and category shared classifiers name. The
    agreement of the ``keyframe`` glimpse with the instruction, ``log sum_c p_glimpse(c) p_text(c)`` per
    attribute, enters the classifier through a learned 2 x 2 map added to Eq. 10's logits. In training the
    heads are supervised from the objects' positions and attributes that simulated samples record
    (``metadata['objects_attr']``, weight ``weight``). Attributes compose where object names do not: a
    held-out "blue block" is a colour seen on a plate and a category seen in other blocks."""

    enabled: bool = False
    colours: tuple[str, ...] = ("red", "green", "blue", "yellow", "orange", "white", "brown", "clear")
    categories: tuple[str, ...] = ("block", "can", "bottle", "fruit", "receptacle")
    keyframe: str = "grasp"  # the glimpse matched to the instruction's target
    weight: float = 0.5  # of the heads' cross-entropies, next to the classifier's
    # Colour reaches the classifier only through the attribute heads: in training, the colour channels of each
    # sample's image (the image encoder's and the glimpses') are permuted at random (one of the 6 orders) for
    # the main path, while the colour head reads the windows in their true colours with a CNN of its own. Every
    # training object is one colour, so a main path that sees colours learns names as colours and calls a
    # held-out blue block a pepsi can; permuted, a red block is also shown blue and a coke can green.
    colour_invariant: bool = False
    # How the text heads name a colour: "learned" (a classifier on the pooled instruction tokens) or "words"
    # (the pooled tokens' cosine similarity to each colour word's own token features, from the frozen text
    # encoder: ``attributes.word_prototypes``). A learned classifier learns names as wholes and called the
    # held-out "blue block" green (0 of 37 held-out instructions that say "blue" named blue); the colour word
    # itself is the same token in any name.
    text_colour: str = "learned"
    # How the text heads name a category: "learned" (a classifier on the pooled instruction tokens) or "words"
    # (the pooled tokens' cosine similarity to the category's nouns, ``category_words``, the best noun of each).
    # Learned, the target of "move the green 7up can" was called a block in 36 of 120 held-out instructions
    # ("green" had been seen on a block and a lime only); the noun "can" is near its prototype (0.8, MiniLM).
    text_category: str = "learned"
    category_words: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(CATEGORY_WORDS))
    # How a glimpse's colour is read (with ``colour_invariant``): "cnn" (a small CNN over the window, which
    # learns shapes and colours together: the shipped scorer's names the held-out blue block's grasp windows
    # blue in 65% of 176) or "pixels" (a per-pixel MLP, pooled with a weight that favours the window's centre:
    # a bag of pixels has no shape to learn; trained alone, 87%). See benchmarks/results/grounding_options.md.
    glimpse_colour: str = "cnn"
    # Where the heads learn from: "joint" (their cross-entropies and, through the agreement, the classifier's
    # loss) or "own" (their cross-entropies only; the agreement reads them detached, the same values). Tried
    # against the pixel head's collapse in the scorer's training (yellow and orange windows called "none"),
    # which it did not cure.
    head_gradients: str = "joint"
    # Which glimpses the heads learn an object from: "nearest" (the object whose centre projects nearest the
    # glimpse centre, within half a window; "none" beyond) or "footprint" (the object whose projected footprint,
    # or a quarter window around its centre, holds the glimpse centre; "none" only when no object's footprint
    # reaches into the window; a glimpse in between is ignored). With "nearest", 47% of the training windows
    # were "none", and 3,941 of 8,999 had part of an object in them (the rim of a grasp that missed, the blue
    # plate beside an off-centre release), so "none" and "yellow" shared their pixels: the per-pixel head named
    # 95% of the yellow windows trained alone and 0-24% inside the scorer's training.
    glimpse_targets: str = "nearest"
    # The share of training samples whose logits are the gate's alone (Eq. 10's logits dropped, per sample):
    # the main path learns names, templates and the trajectory's shape as wholes and the agreement composes
    # attributes, so a gate fitted beside a confident main path weighs the agreement for the training
    # distribution and too little on held-out templates and objects, where the agreement alone picked the
    # target in 91-98% of pick scenes and the two together in 75-94%. 0 = the plain sum.
    main_dropout: float = 0.0
    # Intent heads (``attributes.IntentHeads``): what the instruction asks the arm to do (``intents``: the task
    # family, a push with its direction), named twice, from the instruction's tokens (two learned queries) and
    # from the trajectory's own MTF tokens (pooled), and their agreement ``log sum_v p_traj(v) p_text(v)`` added
    # to the logits through a gate of its own (zero at initialisation). In training the text head learns every
    # sample's intent, the trajectory head the intent of the samples whose trajectory achieved their
    # instruction (label 1). Without it the feasibility-filtered PMAP scorer's errors on the VLA-like sampler
    # were mostly the verb and the push direction (11 of 24 in 100 episodes: a push the wrong way, a pick-up
    # that puts the object down), which the trajectory alone tells.
    intent: bool = False
    intents: tuple[str, ...] = INTENTS

    def __post_init__(self) -> None:
        self.intents = tuple(str(v) for v in self.intents)  # type: ignore[assignment]
        _check(len(self.intents) >= 2 and len(set(self.intents)) == len(self.intents),
               f"attributes.intents must hold >= 2 distinct names; got {self.intents}")
        for option, allowed in (("text_colour", TEXT_COLOURS), ("text_category", TEXT_CATEGORIES),
                                ("glimpse_colour", GLIMPSE_COLOURS), ("glimpse_targets", GLIMPSE_TARGETS),
                                ("head_gradients", HEAD_GRADIENTS)):
            if getattr(self, option) not in allowed:
                raise UnknownNameError(f"attributes.{option} must be one of {allowed}; got {getattr(self, option)!r}")
        self.colours = tuple(str(c) for c in self.colours)  # type: ignore[assignment]
        self.categories = tuple(str(c) for c in self.categories)  # type: ignore[assignment]
        _check(len(self.colours) >= 2 and len(self.categories) >= 2 and len(set(self.colours)) == len(self.colours)
               and len(set(self.categories)) == len(self.categories),
               f"attributes.colours and categories must each hold >= 2 distinct names; got {self.colours}, "
               f"{self.categories}")
        _check(isinstance(self.category_words, dict), "attributes.category_words must map each category to its "
               f"nouns; got {type(self.category_words).__name__}")
        self.category_words = {str(k): (v,) if isinstance(v, str) else tuple(str(w) for w in v)
                               for k, v in self.category_words.items()}
        if self.text_category == "words":
            _check(set(self.category_words) == set(self.categories),
                   f"attributes.category_words must name the nouns of every category {list(self.categories)} and "
                   f"no other; got {sorted(self.category_words)}")
            _check(all(len(v) >= 1 and all(w.strip() for w in v) for v in self.category_words.values()),
                   f"attributes.category_words: every category needs >= 1 non-empty noun; got {self.category_words}")
        _check(self.weight >= 0, f"attributes.weight must be >= 0; got {self.weight}")
        _check(0.0 <= self.main_dropout < 1.0, f"attributes.main_dropout must be in [0, 1); got {self.main_dropout}")
        if self.keyframe not in KEYFRAME_NAMES:
            raise UnknownNameError(f"attributes.keyframe must be one of {KEYFRAME_NAMES}; got {self.keyframe!r}")


@dataclass
class ModelConfig:
    """The PMAP network: widths shared by MTF and TCI, plus the module configs."""

    d_model: int = 512  # d' (Table 1)
    n_heads: int = 8
    d_ff: int = 1024  # feed-forward width of every transformer layer (not given in the paper)
    dropout: float = 0.1
    n_classes: int = 2  # p = softmax(W_o h_itl + b_o) over {hallucinated, aligned}
    mtf: MTFConfig = field(default_factory=MTFConfig)
    tci: TCIConfig = field(default_factory=TCIConfig)
    glimpse: GlimpseConfig = field(default_factory=GlimpseConfig)
    attributes: AttributeConfig = field(default_factory=AttributeConfig)

    def __post_init__(self) -> None:
        _check(not self.attributes.enabled
               or (self.glimpse.enabled and self.attributes.keyframe in self.glimpse.keyframes),
               f"model.attributes needs model.glimpse with the keyframe {self.attributes.keyframe!r}")
        _check(self.d_model % self.n_heads == 0, f"d_model {self.d_model} must be divisible by n_heads {self.n_heads}")
        _check(self.d_ff >= 1, f"d_ff must be >= 1; got {self.d_ff}")
        _check(0.0 <= self.dropout < 1.0, f"dropout must lie in [0, 1); got {self.dropout}")
        _check(self.n_classes == 2, f"the scorer is a 2-way classifier; got n_classes={self.n_classes}")


# --- data and training ---------------------------------------------------------------------------------


@dataclass
class DataConfig:
    """Where the CLI gets its splits: ``synthetic`` or ``package.module:factory`` (see ``data.py``)."""

    source: str = "synthetic"
    options: dict[str, Any] = field(default_factory=dict)  # keyword arguments of the factory
    train_split: str = "train"
    val_split: str = "val"
    test_split: str = "test"


@dataclass
class TrainConfig:
    """Optimisation settings (Table 1) and the training loop's bookkeeping."""

    lr: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.98)
    weight_decay: float = 0.0
    batch_size: int = 64
    epochs: int = 50
    grad_clip: float | None = 1.0
    lr_schedule: str = "constant"  # the paper's; "cosine" decays to 0 over the run (after warmup_steps)
    warmup_steps: int = 0
    val_every_epochs: int = 1  # periodic validation; model selection keeps the best val accuracy
    seed: int = 0
    num_workers: int = 0
    eval_batch_size: int = 256
    # Not in the paper: a pairwise ranking loss between the aligned and misaligned samples of one decision (a
    # scene and an instruction; the dataset's ranking_groups), added to the cross-entropy with this weight. The
    # batches then hold whole groups (group order shuffled per epoch). 0 = off (the paper's objective).
    ranking_weight: float = 0.0

    def __post_init__(self) -> None:
        _check(math.isfinite(self.ranking_weight) and self.ranking_weight >= 0,
               f"train.ranking_weight must be a finite number >= 0; got {self.ranking_weight}")
        self.betas = tuple(float(b) for b in self.betas)  # type: ignore[assignment]
        _check(self.lr > 0, f"train.lr must be > 0; got {self.lr}")
        _check(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas), f"train.betas invalid: {self.betas}")
        _check(self.batch_size >= 1 and self.epochs >= 1,
               f"batch_size/epochs must be >= 1; got {self.batch_size}, {self.epochs}")
        _check(self.lr_schedule in LR_SCHEDULES,
               f"train.lr_schedule must be one of {LR_SCHEDULES}; got {self.lr_schedule!r}")
        _check(self.val_every_epochs >= 1, f"train.val_every_epochs must be >= 1; got {self.val_every_epochs}")


@dataclass
class ScorerConfig:
    """Everything a checkpoint needs to be rebuilt: model, encoders; plus data and training settings."""

    model: ModelConfig = field(default_factory=ModelConfig)
    encoders: EncoderConfig = field(default_factory=EncoderConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    @property
    def input_image_size(self) -> tuple[int, int]:
        """(H, W) of the images the scorer takes: the glimpses' source size when they are on, else the
        image encoder's."""
        return self.model.glimpse.source_size if self.model.glimpse.enabled else self.encoders.image_size

    def architecture_dict(self) -> dict[str, Any]:
        """The part of the config that determines the weights (checked when a checkpoint loads)."""
        d = to_dict(self)
        enc = d["encoders"]
        enc.pop("cache_dir")
        return {"model": d["model"], "encoders": enc}


# --- (de)serialisation ------------------------------------------------------------------------------


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-compatible dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


# Research options removed from the model (2026-12-17; ``CHANGELOG.md``). A checkpoint that names one switched
# off still loads; one that switched it on was trained with heads this code no longer has.
REMOVED_SECTIONS = {"ModelConfig": ("spatial", "grounding", "identity")}


def _drop_removed_sections(cls: type, data: dict[str, Any], where: str) -> dict[str, Any]:
    """``data`` without the ``REMOVED_SECTIONS`` of ``cls`` that are switched off; one switched on is refused."""
    for key in REMOVED_SECTIONS.get(cls.__name__, ()):
        if key in data:
            section = data[key]
            if isinstance(section, dict) and section.get("enabled", False):
                raise InvalidInputError(f"config section '{where}.{key}' is enabled, but model.{key} was removed "
                                        "(see CHANGELOG.md); retrain without it or use an older release")
            data = {k: v for k, v in data.items() if k != key}
    return data


def from_dict(cls: type, data: dict[str, Any], *, where: str = "") -> Any:
    """Build the config dataclass ``cls`` from a nested dict (``reranker.config_io.from_dict``: an unknown key
    raises ``UnknownKeyError`` with the valid names), dropping the removed research options."""
    return config_io.from_dict(cls, data, where=where, prepare=_drop_removed_sections)


REPLACED_KEYS = ("options", "lexicon", "category_words")  # free-form dicts: replaced, not merged


def _deep_merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``, recursively; ``REPLACED_KEYS`` (and a changed ``data.source``'s
    options) are replaced whole, since their keys belong to whatever they configure."""
    out = dict(base)
    for k, v in over.items():
        merge = isinstance(v, dict) and isinstance(out.get(k), dict) and k not in REPLACED_KEYS
        out[k] = _deep_merge(out[k], v) if merge else v
    return out


def _read_yaml(path: Path, seen: tuple[Path, ...] = (), follow_base: bool = True) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise InvalidInputError(f"config 'base:' cycle: {' -> '.join(str(p) for p in (*seen, path))}")
    if not path.is_file():
        raise InvalidInputError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise InvalidInputError(f"config file {path} is not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise InvalidInputError(f"config file {path} must hold a mapping at top level")
    base = data.pop("base", None) if follow_base else None
    if base is not None:
        data = _deep_merge(_read_yaml(path.parent / base, (*seen, path)), data)
    return data


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> ScorerConfig:
    """Read a YAML config (following ``base:``), apply nested ``overrides``, validate, return it. ``path``: a
    file, or the name of a shipped config (``configs/scorer/tiny.yaml``, ``reranker.resources``)."""
    data = _read_yaml(config_path(path))
    if overrides:
        data = _deep_merge(data, overrides)
    return from_dict(ScorerConfig, data)


def read_overlay(path: str | Path) -> dict[str, Any]:
    """An overlay file (``configs/scorer/ablations/*.yaml``): the values a variant changes, applied on top of
    whichever base config is given (``load_config(base, read_overlay(path))``); it names no ``base:``."""
    path = config_path(path)
    data = _read_yaml(path, follow_base=False)  # (refuses a missing or malformed file)
    if "base" in data:
        raise InvalidInputError(f"{path} is an overlay and must not name a base: pass the base config instead")
    return data


def parse_override(text: str) -> dict[str, Any]:
    """``model.mtf.use_s4=false`` -> ``{"model": {"mtf": {"use_s4": False}}}`` (value parsed as YAML)."""
    if "=" not in text:
        raise InvalidInputError(f"override {text!r} must look like section.key=value")
    key, value = text.split("=", 1)
    out: dict[str, Any] = {}
    node = out
    parts = key.strip().split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = yaml.safe_load(value)
    return out
