#!/usr/bin/env bash
# Set up lfdbench and reproduce the seed paper's Table 1 on LASA Angle with the paper's
# five methods. Recomputes every job (force=true; pass force=false to reuse
# finished records) and writes records, tables and index.html to outputs/paper_table1/.
# Nothing under results/ changes: publishing there is an explicit step, printed at the
# end (lfdbench publish outputs/paper_table1 results/paper_table1), or pass --publish.
set -euo pipefail
cd "$(dirname "$0")/.."
publish=0
args=()
for a in "$@"; do
  if [[ "$a" == "--publish" ]]; then publish=1; else args+=("$a"); fi
done
python3 -m pip install --quiet -e .
# OpenBLAS picks its kernels per CPU (or from $OPENBLAS_CORETYPE), and SEDS's and CLF-DM's fits
# end elsewhere with other kernels: results/ was made with the SkylakeX ones (AVX-512), so
# they are used wherever the CPU has them (run records name the kernels: environment.blas)
if grep -qw avx512f /proc/cpuinfo 2>/dev/null && grep -qw avx512bw /proc/cpuinfo &&
   grep -qw avx512dq /proc/cpuinfo && grep -qw avx512vl /proc/cpuinfo; then
  export OPENBLAS_CORETYPE=SkylakeX
else
  echo "no AVX-512 here: OpenBLAS runs other kernels than results/ was made with;" \
       "SEDS and CLF-DM may differ from results/paper_table1 (the records name the kernels)"
fi
lfdbench +experiment=paper_table1 output_root=outputs force=true "${args[@]}"
if [[ $publish == 1 ]]; then
  lfdbench publish outputs/paper_table1 results/paper_table1
else
  echo "outputs/paper_table1/index.html has the tables; to put them in results/:"
  echo "  lfdbench publish outputs/paper_table1 results/paper_table1"
fi
