from hqov3d.cli import main

main()
