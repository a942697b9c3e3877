# Nightly scaling sweep of `medzone run` (benches/sweep.rs).
#
# Builds the release binary, fetches the sweep history (sweep.jsonl) that the
# previous run of this workflow uploaded, appends tonight's sweep at 128 … 2048,
# uploads history and plot again as the `perf-history` artifact, and fails the
# job when `compare` finds a stage more than 10 % slower than in the previous
# sweep (stages under 0.05 s are not judged).
#
# The previous history comes from dawidd6/action-download-artifact, which can
# read artifacts of *other* runs (actions/download-artifact@v4 reads other runs
# only with a run-id and a token, so we would need a lookup step first). It
# takes the newest completed run of this workflow on this branch that has the
# artifact, whatever its conclusion: a run that failed on a regression still
# uploads its history, so the next night compares against it and a regression
# fails one night, not every night until someone resets the baseline. On the
# first run there is nothing to download and compare reports "nothing to
# compare".
#
# Timings are only comparable on the same hardware: hosted runners vary from
# run to run, so set the repository variable PERF_RUNNER to the label of a
# dedicated self-hosted runner for trustworthy comparisons.
name: nightly-perf

on:
  schedule:
    - cron: "17 2 * * *" # 02:17 UTC every night
  workflow_dispatch:
    inputs:
      resolutions:
        description: "Resolutions, comma-separated"
        default: "128,256,512,1024,2048"
      inputs:
        description: "Inputs, comma-separated"
        default: "builtin:soccer-ball,builtin:gear"

permissions:
  contents: read
  actions: read # to list the previous runs' artifacts

concurrency:
  group: nightly-perf
  cancel-in-progress: false

jobs:
  sweep:
    runs-on: ${{ vars.PERF_RUNNER || 'ubuntu-latest' }}
    timeout-minutes: 340
    env:
      CARGO_TERM_COLOR: never
      RESOLUTIONS: ${{ github.event.inputs.resolutions || '128,256,512,1024,2048' }}
      INPUTS: ${{ github.event.inputs.inputs || 'builtin:soccer-ball,builtin:gear' }}
    steps:
      - uses: actions/checkout@v4

      - name: System packages (font for the plot)
        run: |
          sudo apt-get update -qq
          sudo apt-get install -y -qq fonts-dejavu-core

      - name: Rust toolchain
        run: |
          rustup toolchain install stable --profile minimal
          rustup default stable

      - uses: Swatinem/rust-cache@v2

      - name: Build (release binary and the sweep bench)
        run: |
          cargo build --release --locked
          cargo bench --locked --bench sweep --no-run

      - name: Previous sweep history
        uses: dawidd6/action-download-artifact@v6
        with:
          workflow: nightly.yml
          name: perf-history
          path: perf
          branch: ${{ github.ref_name }}
          workflow_conclusion: completed
          search_artifacts: true
          if_no_artifact_found: warn

      - name: Sweep
        # Each run is limited to 90 % of the runner's memory (recorded as
        # out_of_memory when it needs more) and to 90 minutes (timeout); the
        # larger resolutions of an input that hit either are recorded as
        # skipped, so the sweep itself finishes. Runs under 2 minutes are made
        # 3 times and keep each stage's fastest time: single runs on a shared
        # machine differ by far more than the 10 % gate.
        run: |
          mkdir -p perf
          cargo bench --locked --bench sweep -- \
            --resolutions "$RESOLUTIONS" --inputs "$INPUTS" --gamma 0.5 \
            --repeat 3 --repeat-max-seconds 120 --timeout 5400 --out perf

      - name: Upload history and plot
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: perf-history
          path: |
            perf/sweep.jsonl
            perf/sweep.png
          retention-days: 90
          if-no-files-found: warn

      - name: Compare with the previous sweep (fails on a regression)
        run: |
          set +e
          cargo bench --locked --bench sweep -- compare perf/sweep.jsonl > perf/compare.md
          rc=$?
          cat perf/compare.md
          cat perf/compare.md >> "$GITHUB_STEP_SUMMARY"
          exit $rc
