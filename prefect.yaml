# Prefect deployments of tunnelclean's flows. Deploy from the repository root:
#   export TUNNELCLEAN_HOME=$PWD
#   prefect work-pool create tunnelclean --type process
#   prefect deploy --all --no-prompt
#   prefect worker start --pool tunnelclean
# Parameters are the flows' pydantic models (schemas/): a misspelt key is an error.
# Deployment runs of synthesize, denoise and inspect run their tasks on Dask: a local cluster
# sized to the worker's machine, or the cluster at $TUNNELCLEAN_DASK_ADDRESS when the worker's
# environment (or a deployment's job_variables: {env: {TUNNELCLEAN_DASK_ADDRESS: tcp://host:8786}})
# sets it; the dask_address / workers parameters apply to CLI runs.
name: tunnelclean
prefect-version: 3.9.4

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $TUNNELCLEAN_HOME }}"

definitions:
  work_pool: &pool
    name: tunnelclean
    work_queue_name: default

deployments:
  - name: synthesize-dpt
    entrypoint: flows/synthesize.py:synthesize
    description: Generate labelled synthetic road tunnels (dpt preset) on Dask.
    parameters:
      params: {preset: dpt, n: 20, out: data/synthetic/dpt, seed: 0, overwrite: true}
    work_pool: *pool

  - name: synthesize-wuxi
    entrypoint: flows/synthesize.py:synthesize
    description: Generate labelled synthetic metro tunnels (wuxi preset) on Dask.
    parameters:
      params: {preset: wuxi, n: 20, out: data/synthetic/wuxi, seed: 0, overwrite: true}
    work_pool: *pool

  - name: train-wuxi
    entrypoint: flows/train.py:train_flow
    description: Train the metro (lining / other) model on synthetic data.
    parameters:
      params:
        data: [data/synthetic/wuxi-train]
        val: [data/synthetic/wuxi-val]
        out: data/models/wuxi-retrained
        preset: cpu
        max_minutes: 55
    work_pool: *pool

  - name: denoise
    entrypoint: flows/denoise.py:denoise_flow
    description: Clean one cloud (labelled, clean and noise outputs).
    parameters:
      params: {input: inbox/scan.laz, out: out/denoise, model: tunnel, overwrite: true}
    work_pool: *pool

  - name: sections
    entrypoint: flows/sections.py:sections_flow
    description: Cross-section circle / ellipse fits of one cloud into Parquet.
    parameters:
      params: {input: out/denoise/scan.clean.laz, out: out/sections, spacing: 1.0, overwrite: true}
    work_pool: *pool

  - name: compare
    entrypoint: flows/compare.py:compare_flow
    description: Change between two inspection epochs (sections.parquet each).
    parameters:
      params: {old: runs/old/sections.parquet, new: runs/new/sections.parquet, out: out/compare}
    work_pool: *pool

  - name: evaluate
    entrypoint: flows/evaluate.py:evaluate_flow
    description: Table 4 of every method on the synthetic validation sets.
    parameters:
      params:
        clouds: [data/synthetic/wuxi-val]
        out: out/evaluate
        scheme: wuxi
        methods: [randla, geometric, "sor:10:1"]
    work_pool: *pool
    triggers:
      # a finished training run triggers a re-evaluation
      - type: event
        enabled: true
        match:
          prefect.resource.id: prefect.flow-run.*
        match_related:
          prefect.resource.role: flow
          prefect.resource.name: train
        expect:
          - prefect.flow-run.Completed

  # one scheduled inspection per tunnel, monthly; parameters per tunnel
  - name: inspect-metro-line-2
    entrypoint: flows/inspection.py:inspect_flow
    description: Monthly inspection of metro line 2 (the scan dropped in its inbox folder).
    parameters:
      params: {input: inbox/metro-line-2, tunnel: metro-line-2, runs: runs, model: tunnel,
               section_spacing: 1.0, design_radius: 2.75, alert_threshold: 0.005}
    schedules:
      - cron: "0 2 1 * *"
        timezone: Europe/London
    work_pool: *pool

  - name: inspect-road-tunnel-a
    entrypoint: flows/inspection.py:inspect_flow
    description: Monthly inspection of road tunnel A (3-class road model).
    parameters:
      params: {input: inbox/road-tunnel-a, tunnel: road-tunnel-a, runs: runs, model: tunnel,
               section_spacing: 2.0, fit: ellipse, alert_threshold: 0.01}
    schedules:
      - cron: "0 3 1 * *"
        timezone: Europe/London
    work_pool: *pool

  # a new scan arriving in the inbox (announced by watch-inbox) runs an inspection for it
  - name: inspect-on-arrival
    entrypoint: flows/inspection.py:inspect_flow
    description: Inspect each scan the inbox watcher announces.
    parameters:
      params: {input: inbox/scan.laz, tunnel: tunnel, runs: runs, model: tunnel}
    work_pool: *pool
    triggers:
      - type: event
        enabled: true
        match:
          prefect.resource.id: tunnelclean.scan.*
        expect:
          - tunnelclean.scan.arrived
        parameters:
          params:
            input: "{{ event.resource['tunnelclean.path'] }}"
            tunnel: "{{ event.resource['tunnelclean.tunnel'] }}"
            runs: runs
            model: tunnel

  - name: watch-inbox
    entrypoint: flows/watch.py:watch_inbox
    description: Announce new scans in metro line 2's inbox, the folder its monthly inspection reads (every 5 minutes).
    parameters:
      params: {inbox: inbox/metro-line-2, tunnel: metro-line-2}
    schedules:
      - interval: 300
    work_pool: *pool
