from qlog.cli import main

main()
