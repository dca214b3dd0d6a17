name: vitl-rss
scenario: {synthavs: {split: out, index: 3}}
model: {bundle: /tmp/vitl_bundle}
profile: x86-cpu-2
budget: 60
tta: {mode: reference, period_steps: 8}
output_dir: /tmp/vitl_mission/out
