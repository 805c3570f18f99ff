#!/usr/bin/env bash
# A new user's hostile session (issue 12, "Done when"): bad input of every class through the
# hems command, a damaged results folder, and kill -9 of `hems reproduce` at chosen moments.
# Every case must end with exit code 2 and one "error:" line (rc=2 want=2 traceback=0), or
# a correct run; the last lines say whether processes were left behind and whether the
# killed-then-rerun reproduction equals an uninterrupted one. About 2 minutes.
#     bash scripts/hostile_session.sh
repo=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
cd "$work"
echo "working in $work"
check() {  # name, expected rc, command...
  local name=$1 want=$2; shift 2
  "$@" > out.txt 2>&1; local rc=$?
  local tb=$(grep -c Traceback out.txt)
  printf '%-34s rc=%s want=%s traceback=%s | %s\n' "$name" "$rc" "$want" "$tb" "$(grep -m1 -E 'error:|warning:' out.txt | cut -c1-110)"
}
printf '[battery]\ncapacity_wh = inf\n' > inf.toml
printf '[battery]\ncapacity_wh = 1e300\n' > huge.toml
printf '[fridge]\ncapacitance_j_per_c = nan\n' > nan.toml
printf '[simulation]\ndays = true\n' > strict.toml
printf '[simulation]\nstep_s = 420\ndays = 0.7\n' > s420.toml
printf '[simulation]\ndays = 1.0\n' > day.toml
printf '\xff\xfe[simulation]\n' > latin.toml
python3 -c "print('[weather]\npath = \"' + 'a'*5000 + '.csv\"')" > longpath.toml
check inf_capacity 2 hems simulate --config inf.toml --out o1
check huge_capacity 2 hems simulate --config huge.toml --out o1
check nan_capacitance 2 hems simulate --config nan.toml --out o1
check strict_bool_days 2 hems simulate --config strict.toml --out o1
check step_420 2 hems simulate --config s420.toml --out o1
check non_utf8_config 2 hems simulate --config latin.toml --out o1
check long_weather_path 2 hems simulate --config longpath.toml --out o1
touch afile
check out_is_file 2 hems simulate --config day.toml --controller baseline --out afile
check out_under_file 2 hems simulate --config day.toml --controller baseline --out afile/sub
check bench_json_under_file 2 hems bench --quick --cases baseline --json afile/b.json
check inject_duplicate 2 hems simulate --config day.toml --inject seed=3,seed=4 --out o2
check unknown_controller 2 hems simulate --config day.toml --controller nope --out o2
# weather: shifted timestamps and text in a numeric column
REPO="$repo" python3 - <<'PY'
import glob, os
import pandas as pd
src = glob.glob(os.path.join(os.environ['REPO'], 'src/resilient_hems/data/*irma*10min*.csv.gz'))[0]
df = pd.read_csv(src, comment=None)
df.to_csv('ok.csv', index=False)
t = pd.to_datetime(df['time'], utc=True) + pd.Timedelta(hours=5)
s = df.copy(); s['time'] = t.dt.tz_convert('-05:00').map(lambda x: x.isoformat()); s.to_csv('shifted.csv', index=False)
x = df.copy(); x = x.astype({c: object for c in x.columns}); x.iloc[10, 1] = 'n/a?'; x.to_csv('text.csv', index=False)
PY
printf '[weather]\npath = "shifted.csv"\n[simulation]\ndays = 1.0\n' > shifted.toml
printf '[weather]\npath = "text.csv"\n[simulation]\ndays = 1.0\n' > text.toml
check shifted_weather 2 hems simulate --config shifted.toml --controller baseline --out o3
check text_in_weather 2 hems simulate --config text.toml --controller baseline --out o3
# damaged results are recomputed
hems simulate --config day.toml --controller baseline --out o4 > /dev/null 2>&1
f=$(ls o4/timeseries_*.csv | head -1); head -c 2000 "$f" > t && mv t "$f"
check damaged_results_rerun 0 hems simulate --config day.toml --controller baseline --out o4
grep -m2 "note:" out.txt
# kill -9 reproduce at random moments, then rerun: no stray processes, the same table
hems reproduce --config day.toml --out straight > /dev/null 2>&1
for d in 1.5 4 7; do
  hems reproduce --config day.toml --out "$work/killed" > /dev/null 2>&1 & pid=$!
  sleep $d; kill -9 $pid 2>/dev/null; wait $pid 2>/dev/null
  sleep 1; echo "after kill at ${d}s: processes naming the folder: $(pgrep -f "$work/killed" | wc -l)"
done
check rerun_after_kills 0 hems reproduce --config day.toml --out "$work/killed"
python3 - <<'PY'
import json
a = json.load(open('straight/summary.json')); b = json.load(open('killed/summary.json'))
strip = lambda d: {n: {k: v for k, v in m.items() if not k.startswith('solve_time')} for n, m in d.items()}
print('killed+rerun == straight:', strip(a) == strip(b))
PY
