# The docs/ folder as a site: `mkdocs serve`, or `mkdocs build --strict` (tests/test_docs.py runs
# it where mkdocs is installed; both come with the dev extra). The pages are plain Markdown that
# read the same on GitHub.
site_name: ahtbench
site_description: Benchmark and leaderboard harness for human-AI ad hoc teamwork in Overcooked
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Architecture: architecture.md
  - Bring your agent: bring-your-agent.md
  - The game: game.md
  - Partners: partners.md
  - Kitchens: kitchens.md
  - Human data: human-data.md
  - Reference entries and results: reference-entries.md
  - The evaluator and the score: evaluator.md
  - Leaderboard: leaderboard.md
  - Running on a cluster: cluster.md
  - Run a study: study.md
  - Threat model: threat-model.md
  - Performance: performance.md
