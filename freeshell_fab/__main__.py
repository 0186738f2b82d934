from freeshell_fab.cli import main

main()
