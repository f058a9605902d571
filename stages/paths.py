"""Where the pipeline keeps each dataset's files: the one place these names live.

dvc.yaml lists the same paths (it cannot import Python); keep the two in step.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class DatasetPaths:
    """The files of dataset `name`, under `root` (the repository)."""

    name: str
    root: Path = Path(".")

    @property
    def demos(self) -> Path:
        return self.root / "data/demos" / self.name

    @property
    def frames(self) -> Path:
        return self.demos / "frames.parquet"

    @property
    def demos_report(self) -> Path:
        return self.root / "reports/demos" / f"{self.name}.json"

    @property
    def pairs(self) -> Path:
        return self.root / "data/pairs" / self.name

    @property
    def pairs_report(self) -> Path:
        return self.root / "reports/pairs" / f"{self.name}.json"

    def encoder(self, kind: str) -> Path:
        """`kind`: tdc or vae."""
        return self.root / "data/encoders" / self.name / f"{kind}.safetensors"

    def encoder_reports(self, kind: str) -> Path:
        return self.root / "reports/encoders" / self.name / kind

    @property
    def analysis_reports(self) -> Path:
        return self.root / "reports/analysis" / self.name

    def agent_model(self, reward: str) -> Path:
        """`reward`: sparse, vae or tdc."""
        return self.root / "data/agents" / self.name / reward / "model.zip"

    def agent_reports(self, reward: str) -> Path:
        return self.root / "reports/agents" / self.name / reward

    def rollouts(self, reward: str) -> Path:
        return self.root / "data/eval" / self.name / reward / "rollouts.mcap"

    def eval_reports(self, reward: str) -> Path:
        return self.root / "reports/eval" / self.name / reward
