#!/bin/sh
# Seeds the manifest fuzz corpus (default corpus/manifest) from the repository's
# own manifests and bad-manifest fixtures, so the seeds never drift from them.
# The two chapter 5 stacks also go in as one input each: manifest, include,
# URDF and world separated by `%%` lines, their paths renamed to the a.toml,
# b.toml, c.toml that the target writes those parts to.
set -eu
cd "$(dirname "$0")"
out="${1:-corpus/manifest}"
mkdir -p "$out"
for f in ../*.toml ../sim/*.toml ../robot/*.toml ../blocks/*.toml ../worlds/*.toml \
    ../../tests/fixtures/manifests/*.toml; do
    cp "$f" "$out/$(echo "$f" | sed 's|^\(\.\./\)*||; s|/|_|g')"
done
rename() {
    sed -e 's|^include = .*|include = "a.toml"|' \
        -e 's|^world = .*|world = "c.toml"|' \
        -e 's|^urdf = .*|urdf = "b.toml"|' "$1"
}
# combine ROOT INCLUDE WORLD: one input of root, include, URDF, world.
combine() {
    rename "$1"
    printf '%%%%\n'
    if [ -n "$2" ]; then rename "$2"; fi
    printf '%%%%\n'
    cat ../../robots/p3at.urdf
    printf '%%%%\n'
    cat "$3"
}
combine ../sim/flexible.toml ../blocks/chapter5.toml ../worlds/ch5.toml >"$out/combined_flexible"
combine ../sim/virtual_structure.toml "" ../worlds/ch3.toml >"$out/combined_virtual_structure"
