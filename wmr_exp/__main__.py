import sys

try:  # Ctrl-C while Python and Hydra load: one line, as later, not an import traceback
    from wmr_exp.cli import own_process

    own_process()  # before the heavy imports: collector settings of a command-line process

    from wmr_exp.app import main
except KeyboardInterrupt:
    sys.stderr.write("wmr_exp: interrupted: by SIGINT while starting; nothing was written\n")
    raise SystemExit(130) from None

main()
