# The one source of MAIT's recommended architecture. `armait plan` reads it (rag ingests its rules into the
# knowledge section "Architecture rule" of rag/knowledge/mait_architecture.md), the learned planners' recipes read it
# (armait.recipes.CPU_POLICY, PAPER_ENCODERS), and tests/test_architectures.py checks every MaitPolicy section of
# zoo_configs/*.yml against it. Change a recommendation here, after measuring it, and nowhere else.
#
# architectures: named MaitPolicy policy_kwargs. An architecture fixes the keys it lists; a key it leaves out takes
# MaitPolicy's default. Env facts (static_node_features) and run settings (encoding, order) are not architecture.
# rules: per scenario of rag's knowledge base (its `kind: scenario` cards), node ranges that cover N = 1 and up
# without gaps or overlaps, each naming an architecture and saying why.

architectures:
  # What the shipped learned planners use (docs/pretrained.md): an attention-only encoder with the Attention
  # Model's decoder (one layer, keys and values once per instance, the node state read from the action mask).
  mait-cpu:
    d_model: 128
    n_heads: 8
    n_layers: 3
    attention_ratio: 1.0
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
  # mait-cpu with twice the attention layers: at N = 50, 100 and 200 it learned better plans in less training time
  # than the 3-layer model (docs/pretrained.md); the encoder runs once per instance, so depth is cheap.
  mait-cpu-6:
    d_model: 128
    n_heads: 8
    n_layers: 6
    attention_ratio: 1.0
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
  # mait-cpu-6 grown to 8 attention layers (1.8M parameters, about 7.3 MB a checkpoint): the trained 6 layers, then
  # two that start as identity blocks; not recommended: annealed, it did no better (docs/log/benchmarks.md).
  mait-cpu-8:
    d_model: 128
    n_heads: 8
    n_layers: 8
    attention_ratio: 1.0
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
  # mait-cpu-6 with 10 attention layers (2.2M parameters, about 9 MB a checkpoint), trained from scratch at half
  # the 6-layer rate (at 1e-3 it did not learn); not recommended: it ended behind mait-cpu-6 (docs/log/benchmarks.md).
  mait-cpu-10:
    d_model: 128
    n_heads: 8
    n_layers: 10
    attention_ratio: 1.0
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
  # mait-cpu-6 as a MAIT hybrid: 4 attention and 2 Mamba layers (M A A M A A). After the same training as the
  # attention-only mait-cpu-6 (recipe dc50-l6, 12M steps, equal throughput), its plans at N = 500 to 2,000 were the
  # best of the three mixes measured (docs/scale.md, "The hybrid, measured").
  mait-cpu-6-h67:
    d_model: 128
    n_heads: 8
    n_layers: 6
    attention_ratio: 0.67
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
  # The paper's Case 2 layer mix (15 layers, 5 attention and 10 Mamba-2) with the shipped planners' decoder and node
  # state, so that it trains on their recipe family (recipe dc50-p15): 3.65M parameters, a 14.7 MB planner file, over
  # the 10 MB a shipped checkpoint may take; measured in docs/scale.md ("The paper's stack").
  mait-cpu-15-0.3:
    d_model: 128
    n_heads: 8
    n_layers: 15
    attention_ratio: 0.3
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
  # The paper's Case 2 stack (Sec. V-B, N = 500 IoT devices): Mamba-heavy, 5 attention layers of 15.
  mait-15-0.3:
    d_model: 128
    n_heads: 8
    n_layers: 15
    attention_ratio: 0.3
  # The paper's Case 1 stack (Sec. IV-B, 200 UEs): attention-heavy, 7 attention layers of 10.
  mait-10-0.7:
    d_model: 128
    n_heads: 8
    n_layers: 10
    attention_ratio: 0.7

  # The CPU budgets of `armait reproduce table3|table2` (armait.experiments.budgets): the paper's attention-heavy
  # 0.7 mix at d = 64, 4 layers (default) and 3 (quick); mait-32-2 is the smoke budget's, which only runs the code.
  mait-64-4-0.7:
    d_model: 64
    n_heads: 4
    n_layers: 4
    attention_ratio: 0.7
  mait-64-3-0.7:
    d_model: 64
    n_heads: 4
    n_layers: 3
    attention_ratio: 0.7
  mait-32-2:
    d_model: 32
    n_heads: 2
    n_layers: 2
    attention_ratio: 0.7

  # The learned Case 1 planner's model (armait.recipes.MEC_POLICY): it points at 33 candidate moves per decision,
  # not at UEs, so a narrow 2-layer encoder is enough (docs/pretrained.md).
  mait-mec-moves:
    d_model: 64
    n_heads: 4
    n_layers: 2
    attention_ratio: 1.0
    n_decoder_layers: 1
  # The continuous Case 1 planner's model (armait.recipes.MEC_CONTINUOUS_POLICY): one attention and one Mamba-2 layer
  # over the UE positions, encoded once per instance; the slot's tasks and each UAV's offset to every UE reach the two
  # decoder layers as per-(UAV, UE) attention biases and value terms (node_state: pairs), which keeps a training step
  # at O(M N) instead of re-encoding N tokens (docs/mec.md).
  mait-mec-continuous:
    d_model: 64
    n_heads: 4
    n_layers: 2
    attention_ratio: 0.5
    n_decoder_layers: 2
    extractor_kwargs:
      node_state: pairs
  # Tables II and III's shared model (armait reproduce, default budget): the same decoder over four encoder layers,
  # so that the encoders differ and MAIT-1 (3 attention + 1 Mamba-2 layers) and MAIT-2 (1 + 3) are two layouts.
  mait-mec-continuous-4:
    d_model: 64
    n_heads: 4
    n_layers: 4
    attention_ratio: 0.7
    n_decoder_layers: 2
    extractor_kwargs:
      node_state: pairs

rules:
  - scenario: data_collection
    max_nodes: 500
    architecture: mait-cpu-6
    why: >-
      measured: the shipped learned planners for N = 50 to 500 (docs/pretrained.md) use it; their greedy plans came
      1.7 (N = 50), 3.1 (N = 100) and 10.5 (N = 500) points closer to PyVRP than those of the 3-layer mait-cpu; the
      paper's 15-layer Mamba-heavy stack (mait-cpu-15-0.3), trained through the same N = 50 stage (at a quarter of
      the step size, the most it took), planned N = 200 to 2,000 11 to 30 points worse with greedy decoding and took
      twice the plan time (docs/scale.md, "The paper's stack")
  - scenario: data_collection
    min_nodes: 501
    architecture: mait-cpu-6-h67
    why: >-
      measured (docs/scale.md, "The hybrid, measured"): through the whole Case 2 curriculum and the sector fine-tune
      (dc50, dc100, dc200, dcsec), two seeds per arm, the hybrid with 4 attention and 2 Mamba layers and the
      attention-only mait-cpu-6 plan N = 200 to 2,000 within their seed spread of each other (greedy gaps 0.0 to 0.8
      points apart either way, seeds of one arm up to 1.4 points apart), so the shipped planners stay
      attention-only. It is the recommendation for a new training run because its recipe trained on both seeds,
      where the attention-only recipe (learning rate 1e-3 from scratch) saturated its pointer at the tanh clipping
      on 2 of 3 runs; its encoder over a whole N = 2,000 instance takes 0.29 s against 0.36 s, with about 20 MB more
      memory
  # These rules are for the continuous MEC env that `armait plan` and rl-zoo train; no policy has been trained to
  # convergence there, so the paper's rule stands. (The shipped Case 1 planner, mait-mec-moves, acts in the
  # move-choice wrapper armait_envs.mec_moves.MecMoveChoice instead.) mait-cpu does not fit the continuous env: its
  # decoder reads the node state from the action mask, which that env does not have.
  - scenario: mec
    max_nodes: 300
    architecture: mait-10-0.7
    why: >-
      the paper's rule, not measured here: attention-heavy for a small node set, as its Case 1 (200 UEs); the
      boundary at 300 nodes (between the paper's 200 and 500) is our interpolation
  - scenario: mec
    min_nodes: 301
    architecture: mait-15-0.3
    why: >-
      the paper's rule, not measured here: Mamba-heavy and deeper for a large node set, as its Case 2 (500 nodes)
