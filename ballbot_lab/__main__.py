from ballbot_lab.cli.main import main

if __name__ == "__main__":  # a worker process may import this module again; it must not rerun the CLI
    main()
