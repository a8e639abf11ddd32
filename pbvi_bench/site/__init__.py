"""The static leaderboard site: `build_site` writes HTML pages, SVG figures and two small assets.

Modules: `methods` (the numbers: one `Method` per policy, config and protocol, through
`leaderboard.aggregate`), `front` (the paper's claims and their verdicts), `reproduce` (the
command that reruns a method), `figures` (SVG), `html` (escaped pieces), `pages` (the pages),
`build` (the folder). `assets/site.js` sorts and filters the tables; `assets/site.css` styles them.
"""

from __future__ import annotations

from pbvi_bench.site.build import ASSETS, SiteResult, build_site

__all__ = ["ASSETS", "SiteResult", "build_site"]
