#!/usr/bin/env bash
# Inside an X display: starts the `minimal` example as a user would, waits for its first frames,
# takes three screenshots of the display 1 s apart (minimal_rest.png, minimal_mid.png,
# minimal.png in $1), stops the app, and checks that the picture is not blank and that the bar
# moved between two shots in a row. (Two shots alone can catch the sway at the same height on
# either side of a turning point; of three, two in a row then differ.)
set -euo pipefail
dir="$1"
bin="$CARGO_TARGET_DIR/debug/examples/minimal"
"$bin" &
app=$!
trap 'kill $app 2>/dev/null || true' EXIT
# software rendering needs a while for its pipelines: wait until the picture holds the bar
for _ in $(seq 1 120); do
  sleep 1
  kill -0 $app 2>/dev/null || { echo "minimal exited early" >&2; exit 1; }
  import -window root "$dir/minimal_rest.png" 2>/dev/null || continue
  colours=$(convert "$dir/minimal_rest.png" -format %k info:)
  [ "$colours" -gt 50 ] && break
done
sleep 1
import -window root "$dir/minimal_mid.png"
sleep 1
import -window root "$dir/minimal.png"
kill $app
pixels=$(convert "$dir/minimal.png" -format '%[fx:w*h]' info:)
# pixels that differ from the top-left (background) pixel (at least 1 %: the bar is thin), and
# pixels changed between the shots (at least 0.2 %)
background=$(convert "$dir/minimal.png" -format '%[pixel:p{0,0}]' info:)
filled=$(convert "$dir/minimal.png" -fill black +opaque "$background" -fill white -opaque "$background" \
  -format '%[fx:mean*w*h]' info: | cut -d. -f1)
filled=$(( pixels - filled ))
changed_between() {
  compare -metric AE -fuzz 3% "$1" "$2" null: 2>&1 | cut -d' ' -f1 | cut -d. -f1 || true
}
first=$(changed_between "$dir/minimal_rest.png" "$dir/minimal_mid.png")
second=$(changed_between "$dir/minimal_mid.png" "$dir/minimal.png")
changed=$(( first > second ? first : second ))
echo "minimal: $(( 100 * filled / pixels )) % of the picture drawn, $changed pixels changed"
[ $(( 100 * filled )) -ge "$pixels" ] || { echo "minimal: the picture is blank" >&2; exit 1; }
[ $(( 500 * changed )) -ge "$pixels" ] || { echo "minimal: the bar did not move" >&2; exit 1; }
