"""``python -m sim_vehicle_stub``: the same CLI as the ``sim-vehicle`` console script."""

from sim_vehicle_stub.cli import main

if __name__ == "__main__":
    main()
