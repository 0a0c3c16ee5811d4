# The documentation site: `mkdocs build --strict` (a step of .ci/run) writes it to site/.
site_name: capswarm-qp
site_description: Capability-driven swarm control by pseudoinverse and quadratic programming
docs_dir: docs/pages
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.indexes, content.code.copy]
hooks:
  - docs/mkdocs_hooks.py
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
      # GitHub's anchors, so that a link works both on the forge and on the site
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
