#!/bin/bash
# One device call for issue 5's episode goals with the physics where the paper had it: MuJoCo C on the
# host (Gymnasium's Hopper-v4), the paper-size U-Net and the ensemble on the GPU, one jitted policy
# call per step (experiments/timing.py --parts ea_host,dd_host; random weights, EA delta 0.92061 as
# session 7's MJX episode). First under CUDA-graph command buffers that also capture loops (the
# K-step sampler is one lax.scan: one graph per plan), EA's 1000-step episode then DD's (1000 plans);
# then EA again under XLA's default flags, to say what the command buffers did.
# $OUT gets episode_timing_{cmdbuf,default}.json, timing_meta_{cmdbuf,default}.json and logs.tgz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-450}; source tools/device/clock.sh  # left, stage, the wheel preflight
CMDBUF=${CMDBUF:---xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL}
RO=.data/random_obs_hopper.npy  # make it on the CPU: python experiments/timing.py --save-random-obs $RO; carry it
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 $( [ -f $RO ] && echo --random-obs $RO )"
XLA_FLAGS="$CMDBUF" stage ${CMDBUF_SECONDS:-320} python3 $common --parts ${PARTS:-ea_host,dd_host} --dd-episode-steps ${DD_STEPS:-1000} \
  --out /tmp/th_cmdbuf > /tmp/logs/timing_cmdbuf.log 2>&1
echo "command buffers ($CMDBUF) rc=$?"
stage 200 python3 $common --parts ea_host --out /tmp/th_default > /tmp/logs/timing_default.log 2>&1
echo "default flags rc=$?"
for v in cmdbuf default; do
  cp /tmp/th_$v/episode_timing.json "$OUT"/episode_timing_$v.json 2>/dev/null
  cp /tmp/th_$v/timing_meta.json "$OUT"/timing_meta_$v.json 2>/dev/null
  cp -r /tmp/th_$v /tmp/logs/ 2>/dev/null
done
tar czf "$OUT/logs.tgz" -C /tmp logs
for v in cmdbuf default; do echo "== $v"; grep -v -i warp /tmp/logs/timing_$v.log | grep -v "^{" | tail -8; done
