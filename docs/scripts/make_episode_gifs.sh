#!/usr/bin/env bash
# One episode per controller, as shown on the benchmark page (docs/concepts/benchmark.rst).
# Run from the repository root: bash docs/scripts/make_episode_gifs.sh
set -euo pipefail
LAPCTL=.venv/bin/lapctl
for c in random ibvs ibvs-discrete dqn; do
    $LAPCTL render --controller "$c" --task recover --scenario B --seed 7 --scale 2 --fps 5 \
        --out "docs/images/episode_$c.gif"
done
$LAPCTL render --controller ibvs-gated --task track --trajectory curve --scenario B --seed 7 \
    --scale 1 --fps 5 --out docs/images/episode_ibvs-gated_track.gif
