from ccmma_cli.cli import main

main()
