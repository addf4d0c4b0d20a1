"""``python -m sb3_bae.zoo``: (re)write the YAML files of ``sb3_bae/zoo/hyperparams/`` from the experiment settings."""

from sb3_bae.zoo.configs import main

if __name__ == "__main__":
    main()
