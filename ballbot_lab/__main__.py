from ballbot_lab.cli.main import main

main()
