from wmr_exp.app import main

main()
