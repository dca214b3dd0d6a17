#!/bin/bash
# Issue 14: bench figures before (7916ca5, /tmp/wt_before) and after the redesign (a tree given as $1), same commands.
T=$1; O=$2; mkdir -p $O; cd $T && . /work/main/.venv/bin/activate
export PYTHONPATH=$T SEARCHTTA_AVS_BENCH=/work/shared/data/avs-bench
b() { name=$1; shift; python -m onboard.cli bench --quiet --workers 1 --json $O/$name.json "$@" > $O/$name.log 2>&1; echo "$name rc $?"; }
b gt_lawnmower --suite avs-gt --planner lawnmower --budget 256
b gt_is --suite avs-gt --planner is --budget 256
b synth_out_none --suite synth --split out --planner is --budget 256 --episodes 200
b synth_out_tta --suite synth --split out --planner is --budget 256 --episodes 200 --tta $3
echo DONE
