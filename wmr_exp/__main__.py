from wmr_exp.cli import own_process

own_process()  # before the heavy imports: collector settings of a command-line process

from wmr_exp.app import main  # noqa: E402

main()
