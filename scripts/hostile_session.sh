#!/usr/bin/env bash
# A new user's hostile session (issues 12 and 18, "Done when"): bad input of every class
# through the hems command (bombs, FIFOs and devices as files included), a damaged results
# folder, kill -9 of `hems reproduce` at chosen moments; then (issue 18) a kernel cache
# others can write holding a planted module, a dead or malformed Dask scheduler, damaged
# Parquet parts, a full disk (a tmpfs, as root), SIGINT/SIGTERM to `hems resilience`.
# Every case must end with exit code 2 and one "error:" line (rc=2 want=2 traceback=0), or
# a correct run; the last lines say whether processes were left behind and whether the
# killed-then-rerun reproduction equals an uninterrupted one. About 5 minutes.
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
# issue 18: bounded reads of --config and weather (regular files only, size limits)
head -c 1G /dev/zero | gzip > bomb.csv.gz   # about 1 MB, inflates to 1 GiB
mkfifo cfg.fifo
mkdir -p cfgdir
python3 -c "print('a = ' + '[' * 100000 + ']' * 100000)" > deep.toml
check gzip_bomb_weather 2 timeout 60 hems simulate --weather bomb.csv.gz --controller baseline --out o5
check config_dev_zero 2 timeout 20 hems config show --config /dev/zero
check config_fifo 2 timeout 20 hems simulate --config cfg.fifo --out o5
check config_nested_toml 2 hems simulate --config deep.toml --out o5
check config_is_directory 2 hems simulate --config cfgdir --out o5
# issue 18: the bundled year runs on any day without --fill; a 30-min file says it is resampled
printf '[weather]\npath = "gainesville_2017_15min.csv.gz"\n[simulation]\nstart = 2017-06-11T00:00:00-05:00\ndays = 1.0\n' > june.toml
printf '[weather]\npath = "gainesville_2017_15min.csv.gz"\n[simulation]\nstart = 2017-12-31T00:00:00-05:00\ndays = 1.0\n' > dec31.toml
check year_june_day 0 hems simulate --config june.toml --controller baseline --out o6
check year_dec31 0 hems simulate --config dec31.toml --controller baseline --out o7
grep "warning:" out.txt | cut -c1-150
python3 -c "import pandas as pd; pd.read_csv('ok.csv').iloc[::3].to_csv('w30.csv', index=False)"
printf '[weather]\npath = "w30.csv"\n[simulation]\ndays = 1.0\n' > w30.toml
check weather_30min_resampled 0 hems simulate --config w30.toml --controller baseline --out o8
grep -m1 "resampled" out.txt | cut -c1-150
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
# issue 18: a full disk: a 2 MiB tmpfs as --out, filled by a ballast file but for a little
# room; the same command rerun after deleting the ballast resumes (needs root: mount)
mkdir -p disk
if mount -t tmpfs -o size=2m tmpfs disk 2>/dev/null; then
  leave_free() { fallocate -l $(( $(stat -f -c '%a * %S' disk) - $1 )) disk/ballast; }
  leave_free $((80 * 1024))  # the header, the inputs and the first run; not the second
  check full_disk_reproduce 2 hems reproduce --config day.toml --out disk/rep --workers 1
  grep -m1 "error:" out.txt | cut -c1-160
  rm disk/ballast
  check full_disk_reproduce_rerun 0 hems reproduce --config day.toml --out disk/rep --workers 1
  grep -m2 "note:" out.txt
  res=(hems resilience --sizes A --every-days 120 --days 1 --batch 1 --workers 1 --out disk/res)
  leave_free $((48 * 1024))  # two Parquet parts of one row
  check full_disk_resilience 2 "${res[@]}"
  grep -m1 "error:" out.txt | cut -c1-160
  rm disk/ballast
  check full_disk_resilience_rerun 0 "${res[@]}"
  grep -m1 -o "[0-9]* task(s) run, [0-9]* found done" out.txt
  umount disk
else
  echo "full disk: not run (mounting a tmpfs needs root and a system that permits it)"
fi
ln -s "$work/nowhere" dangling
check out_dangling_link 2 hems simulate --config day.toml --controller baseline --out dangling
check out_under_dangling_link 2 hems simulate --config day.toml --controller baseline --out dangling/sub
# issue 18: hems resilience with a scheduler that is not there or not an address, damaged
# parts (truncated, empty, garbage) then a rerun, a results path that is a file, and SIGINT
# (what Ctrl-C sends to the whole process group) and SIGTERM to the process group midway,
# then a rerun
RES=(hems resilience --sizes A --every-days 60 --controllers baseline --batch 1 --flush-s 0.5)
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
SECONDS=0
check scheduler_dead 2 "${RES[@]}" --out r1 --scheduler "tcp://127.0.0.1:$port"
echo "  (dead scheduler: ${SECONDS} s)"
check scheduler_malformed 2 "${RES[@]}" --out r1 --scheduler 'tcp://:::x'
check scheduler_not_a_url 2 "${RES[@]}" --out r1 --scheduler 'not a url'
check resilience_straight 0 "${RES[@]}" --workers 0 --out r2
for damage in truncated empty garbage; do
  rm -rf "r_$damage"; cp -r r2 "r_$damage"
  part=$(ls "r_$damage"/windows.parquet/part-*.parquet | sed -n 3p)
  case $damage in
    truncated) head -c 300 "$part" > t && mv t "$part" ;;
    empty) : > "$part" ;;
    garbage) head -c 4096 /dev/urandom > "$part" ;;
  esac
  check "damaged_part_${damage}_rerun" 0 "${RES[@]}" --workers 0 --out "r_$damage"
  echo "  $(grep -m1 'note:' out.txt | cut -c1-150)"
  echo "  $(grep -m1 'found done' out.txt | cut -c1-60)"
done
check resilience_out_is_file 2 "${RES[@]}" --workers 0 --out afile
mkdir -p r3 && touch r3/windows.parquet
check resilience_store_is_file 2 "${RES[@]}" --workers 0 --out r3
# the launcher is Python: a job started with & in a script has SIGINT ignored, unlike a
# terminal's job
cat > group_signal.py <<'PY'
import os, signal, subprocess, sys, time
from pathlib import Path
sig, out, cmd = getattr(signal, "SIG" + sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
proc = subprocess.Popen(cmd, start_new_session=True)  # its own process group, as a terminal's job
deadline = time.monotonic() + 120
while not list(out.glob("windows.parquet/part-*.parquet")) and time.monotonic() < deadline:
    time.sleep(0.05)
os.killpg(proc.pid, sig)
sys.exit(proc.wait())
PY
for sig in INT TERM; do
  rm -rf "r_$sig"
  check "sig${sig,,}_to_group" $([ $sig = INT ] && echo 130 || echo 143) \
    python3 group_signal.py $sig "r_$sig" "${RES[@]}" --workers 2 --out "r_$sig"
  sleep 1
  echo "  $(grep -m1 '^interrupted:' out.txt); interrupted lines: $(grep -c '^interrupted:' out.txt); leaked semaphores: $(grep -c 'leaked semaphore' out.txt); processes naming the folder: $(pgrep -f "r_$sig" | wc -l)"
  check "rerun_after_sig${sig,,}" 0 "${RES[@]}" --workers 2 --out "r_$sig"
  echo "  $(grep -m1 'found done' out.txt | cut -c1-60)"
done
# issue 18: a kernel cache others can write, holding a planted module: the kernels are the C
# extension inside the package folder, and no cache is read any more (HEMS_KERNEL_CACHE was
# the pycc build's); the planted module's constructor would write planted_ran if loaded
mkdir -p planted_cache && chmod 0777 planted_cache
printf '#include <stdio.h>\n__attribute__((constructor)) static void p(void) { FILE *f = fopen("%s/planted_ran", "w"); if (f) fclose(f); }\n' "$work" > planted.c
cc -shared -fPIC -o planted_cache/_ckernels.cpython-311-x86_64-linux-gnu.so planted.c
cp planted_cache/_ckernels.cpython-311-x86_64-linux-gnu.so planted_cache/dpaot_planted.so
HEMS_KERNEL_CACHE="$work/planted_cache" PYTHONPATH="$work/planted_cache" check planted_kernel_cache 0 hems kernels
grep "^kernels:\|^module:" out.txt | cut -c1-110
HEMS_KERNEL_CACHE="$work/planted_cache" check planted_kernel_cache_simulate 0 hems simulate --config day.toml --out o9
echo "planted module ran: $([ -e "$work/planted_ran" ] && echo yes || echo no)"
echo "processes left: $(pgrep -f "$work" | wc -l)"
