# The docs site: docs/*.md plus an API reference generated from the docstrings (mkdocstrings).
# Build: pip install -e '.[docs]' && mkdocs build --strict   (site/index.html; mkdocs serve to browse)
site_name: refdem
site_description: Reference DEM and contact-network toolkit for slow, dense granular flows (2D disks)
docs_dir: docs
site_dir: site
use_directory_urls: false
strict: true
exclude_docs: |
  tutorial/*.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn
theme:
  name: readthedocs
markdown_extensions:
  - tables
  - fenced_code
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
extra_javascript:
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-chtml.js
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            # the docstrings are prose with numpy-style sections in places: do not fail the
            # build on free text that the numpy parser takes for an unknown parameter
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Background: background.md
  - Tutorial: tutorial.md
  - Physics: physics.md
  - Contact laws: contact_laws.md
  - Architecture: architecture.md
  - Extending (a law, a boundary): extending.md
  - Scenes: scenes.md
  - Trajectories: trajectory.md
  - Reliability: reliability.md
  - Python API: api.md
  - Shear cell: shear_cell.md
  - Fragile clusters: fragile_clusters.md
  - Power laws: powerlaw.md
  - Stick-slip: stickslip.md
  - Analysis: analysis.md
  - Studies: study.md
  - Reproducing the paper: reproduction.md
  - Interoperability: interop.md
  - Videos: animate.md
  - Parallel runs: parallel.md
  - Accuracy: accuracy.md
  - Performance: performance.md
  - Benchmarks: bench.md
  - Compiled engine: compiled.md
  - API reference:
      - reference/scene.md
      - reference/simulate.md
      - reference/contact.md
      - reference/laws.md
      - reference/kernels.md
      - reference/forces.md
      - reference/walls.md
      - reference/observe.md
      - reference/io_h5md.md
      - reference/network.md
      - reference/cascade.md
      - reference/powerlaw.md
      - reference/stickslip.md
      - reference/analysis.md
      - reference/study.md
      - reference/compare.md
      - reference/interop.md
      - reference/animate.md
