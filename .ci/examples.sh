#!/usr/bin/env bash
# Runs every example in a real window under Xvfb on Mesa's software Vulkan adapter (lavapipe).
#
# The examples with the capture harness (examples/common) run a fixed number of frames, save a
# rest and a deformed screenshot, check that the picture is not blank and that the deformation
# changed it, and exit. `minimal` is the README's quick start and has no harness: it runs as a
# user would start it, and two screenshots of the X display, taken seconds apart, are checked the
# same way (not blank, and different: the bar sways).
#
# The examples are built with the `examples` feature (which holds `render`), so the pictures show what the direct upload
# of deformed vertices puts on screen (bounds and culling included).
#
# Installs Debian's xvfb, mesa-vulkan-drivers and imagemagick when they are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/bevy_deform/target}"
need=()
command -v xvfb-run >/dev/null || need+=(xvfb xauth)
ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1 || need+=(mesa-vulkan-drivers libvulkan1)
command -v import >/dev/null && command -v compare >/dev/null || need+=(imagemagick)
if [ ${#need[@]} -gt 0 ]; then
  echo "installing ${need[*]}"
  apt-get update -q
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}"
fi
out="${DEFORM_CAPTURE:-$CARGO_TARGET_DIR/screenshots}"
mkdir -p "$out"
examples="${*:-minimal arap_drag gltf_deform many_instances pose_blend deformation_transfer skinned_fox}"
for ex in $examples; do
  echo "== example $ex"
  cargo build --locked -q --features examples --example "$ex"
  if [ "$ex" = minimal ]; then
    WGPU_BACKEND=vulkan xvfb-run -a -s "-screen 0 1280x720x24" bash .ci/screenshot_minimal.sh "$out"
  else
    DEFORM_CAPTURE="$out" WGPU_BACKEND=vulkan \
      xvfb-run -a -s "-screen 0 1280x720x24" timeout 600 cargo run --locked -q --features examples --example "$ex"
  fi
done
echo "screenshots in $out"
