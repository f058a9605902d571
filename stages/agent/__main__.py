from stages.agent.train import main
from stages.errors import run_cli

run_cli(main)
