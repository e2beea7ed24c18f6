from forksight.cli.main import main

main()
