#!/usr/bin/env bash
# Runs every example in a real window under Xvfb on Mesa's software Vulkan adapter (lavapipe):
# each runs a fixed number of frames, saves a rest and a deformed screenshot, checks that the
# picture is not blank and that the deformation changed it, and exits (crates/examples/src/lib.rs).
# Installs Debian's xvfb and mesa-vulkan-drivers when they are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/bevy_deform/target}"
need=()
command -v xvfb-run >/dev/null || need+=(xvfb xauth)
ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1 || need+=(mesa-vulkan-drivers libvulkan1)
if [ ${#need[@]} -gt 0 ]; then
  echo "installing ${need[*]}"
  apt-get update -q
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}"
fi
out="${DEFORM_CAPTURE:-$CARGO_TARGET_DIR/screenshots}"
examples="${*:-minimal arap_drag gltf_deform many_instances pose_blend deformation_transfer}"
for ex in $examples; do
  echo "== example $ex"
  DEFORM_CAPTURE="$out" WGPU_BACKEND=vulkan \
    xvfb-run -a -s "-screen 0 1280x720x24" timeout 600 cargo run --locked -q --example "$ex"
done
echo "screenshots in $out"
