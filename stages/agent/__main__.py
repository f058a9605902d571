from stages.agent.train import main

main()
