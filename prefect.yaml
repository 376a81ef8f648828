# Prefect deployments of tunnelclean's flows (filled out with schedules and triggers by the
# orchestration work; see README "Orchestration").
name: tunnelclean
prefect-version: 3.9.4

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $TUNNELCLEAN_HOME }}"

deployments:
  - name: synthesize
    entrypoint: flows/synthesize.py:synthesize
    description: Generate labelled synthetic tunnels on Dask.
    parameters:
      params:
        preset: dpt
        n: 20
        out: data/synthetic/dpt
        seed: 0
    work_pool:
      name: tunnelclean
