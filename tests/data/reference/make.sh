#!/bin/sh
# Regenerate the reference logs of tests/test_replay_tcm.py from their scenarios with our own
# closed loop. Do this only when a change of the plant or the TCM is intended: the replay test
# exists to notice unintended ones. Run from the repository root.
set -e
here=tests/data/reference
for toml in "$here"/*.toml; do
    name=$(basename "$toml" .toml)
    out=$(mktemp -d)
    dct-hil run "$toml" --out "$out" >/dev/null
    gzip -9 -n -c "$out/can.log" > "$here/$name.log.gz"
    rm -r "$out"
    echo "$here/$name.log.gz"
done
