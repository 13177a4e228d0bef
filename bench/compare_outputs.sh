#!/usr/bin/env bash
# bench/compare_outputs.sh OLD_PCAVOID NEW_PCAVOID
#
# A refactoring check: runs every command (info, replay to CSV and JSONL, sweep, strict replay,
# bad options) with two installed pcavoid commands on the sample logs and on the real logs of
# ../shared/real_logs (when present), and reports every difference in stdout, stderr, exit code
# and output files. The sweeps' compute_us column is a timing: compare the rest with
#   cut -d, -f1-17 results.csv
# Make the old one with: git worktree add /tmp/old REV && python3 -m venv /tmp/vo &&
#   /tmp/vo/bin/pip install /tmp/old
set -u
OLD=$1; NEW=$2
REPO="$(cd "$(dirname "$0")/.." && pwd)"
S="$REPO/sample_logs"; R="$REPO/../shared/real_logs"
W=$(mktemp -d); cd "$W"; echo "outputs in $W"
n=0; bad=0
run() {  # run NAME ARGS... (output folder/file named OUT in args)
  local name=$1; shift
  for side in old new; do
    bin=$OLD; [ $side = new ] && bin=$NEW
    mkdir -p $side; args=("${@//OUT/$side/$name}")
    "$bin" "${args[@]}" > $side/$name.stdout 2> $side/$name.stderr; echo $? > $side/$name.rc
    sed -i "s#$side/$name#OUT#g" $side/$name.stdout $side/$name.stderr
  done
  n=$((n+1))
  for ext in stdout stderr rc; do
    if ! cmp -s old/$name.$ext new/$name.$ext; then echo "DIFF $name.$ext"; diff old/$name.$ext new/$name.$ext | head -5; bad=$((bad+1)); fi
  done
  if [ -e old/$name ]; then
    if [ -d old/$name ]; then
      for f in old/$name/*.csv old/$name/*.jsonl; do [ -e "$f" ] || continue; cmp -s "$f" "new/$name/$(basename $f)" || { echo "DIFF $f"; bad=$((bad+1)); }; done
      (cd old/$name && ls) > /tmp/l1; (cd new/$name && ls) > /tmp/l2; cmp -s /tmp/l1 /tmp/l2 || { echo "DIFF files of $name"; diff /tmp/l1 /tmp/l2; }
    else cmp -s old/$name new/$name || { echo "DIFF file $name"; bad=$((bad+1)); }; fi
  fi
}
for log in $S/corridor.mcap $S/corridor_ros1.bag $S/corridor_ros2 $S/corridor_ros2_mcap $S/paper_profile.mcap $S/sonar_ring.bag $(ls -d $R/ros1/*.bag $R/ros2/* 2>/dev/null); do
  b=$(basename $log)
  run info_$b info $log
  run replay_$b.csv replay $log -o OUT --kernel greedy --kernel gaussian --kernel box:radius=2 --alpha 1,2 --sector-width 5,10
  run replay_$b.jsonl replay $log -o OUT --fov 360 --edge wrap --no-return nan --start +1
  run sweep_$b sweep $log -o OUT --alpha 0.5,1 --beta 0,1 --sector-width 5,10
  run strict_$b replay $log --strict -o OUT
done
run sweep_all sweep $S/*.mcap $S/*.bag -o OUT --rank-by spike_rate --top 3 --seed 3 --robot-width 0.7
printf 'kernels: [greedy, {name: gaussian, w: [0.5, 1]}]\nalpha: [1, 2]\nrank_by: regret_mean\nrobot_width: 0.6\n' > grid.yaml
run sweep_grid sweep $S/corridor.mcap -o OUT --grid grid.yaml --alpha 3
run bad_z replay $S/corridor.mcap --z-min 1 --z-max 0
run bad_rank sweep $S/corridor.mcap -o OUT --rank-by nope
run bad_topics sweep $S/corridor.mcap -o OUT --topic /a --topic /b
run wrap_bad replay $S/corridor.mcap --edge wrap
run max_cfg replay $S/corridor.mcap --alpha 1,2,3 --max-configs 2
echo "$n comparisons, $bad differences"
