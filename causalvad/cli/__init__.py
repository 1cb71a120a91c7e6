"""The `causalvad` command: one module per stage, each with ``register(subparsers)``, listed in
pipeline order.

    causalvad generate --out runs/world --preset nano
    causalvad world-stats --data runs/world
    causalvad train --data runs/world --out runs/vad --preset nano
    causalvad build-dictionary --checkpoint runs/vad --data runs/world --out runs/dict.safetensors
    causalvad train --data runs/world --out runs/causalvad --preset nano --scis both --dictionary runs/dict.safetensors
    causalvad evaluate --data runs/world --split val --checkpoint runs/causalvad --out runs/metrics.json
    causalvad reproduce --preset nano --out demo

Each module's top-level imports stay light (no torch, matplotlib or the world's simulator), so
building the parser costs little; a handler imports its stage's heavy modules when it runs.

Imports: every floor below it (reproduce/, audit/, sim/, eval/, engine/, world/, viz/, data/, the base floor).
"""

from causalvad.cli.main import main

__all__ = ["main"]
