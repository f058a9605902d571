"""The paper's own numbers ("Learning Visual Embeddings for Reinforcement Learning"), the one place
they live: the stages write them beside ours, the report sets them side by side."""

from __future__ import annotations

#: Table 1: TDC test accuracy by (grid size, mazes).
TABLE1 = {(8, 1000): 0.84, (8, 10000): 0.88, (16, 1000): 0.90, (16, 10000): 0.96}

#: Table 2 by grid size (its k is the cosine one; its ρ are Pearson, against the time difference).
TABLE2 = {8: {"k": 1.0, "rho_emb": 0.739, "rho_raw": 0.314}, 16: {"k": 0.99, "rho_emb": 0.856, "rho_raw": 0.640}}

#: Figure 7 (16×16 TDC training), as §5.1 describes it.
FIGURE7 = "accuracy stagnant at ~20 % for the first 3 epochs, then a sudden rise, saturating at ~96 %"

#: §5.2, read off Figures 8-11, by (grid size, checkpoint_every, reward).
AGENTS = {
    (8, 4, "sparse"): {"mean_steps_per_maze": "~15"},
    (8, 4, "vae"): {"mean_steps_per_maze": "<10", "max_checkpoint": "~50"},
    (8, 4, "tdc"): {"mean_steps_per_maze": "<10", "max_checkpoint": "~80"},
    (16, 4, "sparse"): {"mean_steps_per_maze": "100+ (never solves a maze)"},
    (16, 4, "vae"): {"mean_steps_per_maze": "~30", "max_checkpoint": "~35"},
    (16, 4, "tdc"): {"mean_steps_per_maze": "~30", "max_checkpoint": "~80"},
    (16, 8, "vae"): {"mean_steps_per_maze": "~40"},
    (16, 8, "tdc"): {"mean_steps_per_maze": "~40"},
}

#: The paper's budgets (§4.2): encoder epochs over the 500k training pairs, PPO steps per run.
BUDGET = {"encoder_epochs": 15, "train_pairs": 500_000, "agent_timesteps": 6_000_000}
