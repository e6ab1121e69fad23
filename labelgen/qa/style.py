"""The report's stylesheet, inlined into report.html's <style> by :mod:`labelgen.qa.html`."""

CSS = """
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; font-size: 15px;
       color: #1d2330; background: #f3f5f8; margin: 0; line-height: 1.45; }
main { max-width: 1220px; margin: 0 auto; padding: 0 24px 48px; }
header.top { background: #1d2330; color: #fff; padding: 22px 0 18px; margin-bottom: 22px; }
header.top .inner { max-width: 1220px; margin: 0 auto; padding: 0 24px; display: flex; align-items: center; gap: 22px; }
header.top h1 { font-size: 26px; margin: 0 0 4px; font-weight: 650; letter-spacing: 0.2px; }
header.top .meta { color: #b8c1d1; font-size: 13.5px; }
.verdict { font-size: 24px; font-weight: 800; padding: 10px 22px; border-radius: 8px; letter-spacing: 1px; white-space: nowrap; }
.verdict.pass { background: #1e9e5a; } .verdict.fail { background: #d63a3a; } .verdict.none { background: #6b7487; font-size: 18px; }
section, .card { background: #fff; border-radius: 10px; box-shadow: 0 1px 3px rgba(20,30,50,.12); padding: 18px 22px; margin: 0 0 18px; }
h2 { font-size: 21px; margin: 6px 0 12px; border-bottom: 2px solid #e3e7ee; padding-bottom: 6px; }
h2 small, h3 small { color: #6b7487; font-weight: 400; font-size: 14px; }
h3 { font-size: 17px; margin: 22px 0 8px; color: #25324a; }
.cards { display: grid; grid-template-columns: repeat(auto-fill, minmax(165px, 1fr)); gap: 10px; margin: 8px 0 6px; }
.kpi { background: #f6f8fb; border: 1px solid #e3e7ee; border-radius: 8px; padding: 9px 12px; }
.kpi .v { font-size: 21px; font-weight: 700; font-variant-numeric: tabular-nums; }
.kpi .l { font-size: 12.5px; color: #5b6577; }
.kpi.bad { background: #fdeaea; border-color: #f1a7a7; } .kpi.bad .v { color: #b82424; }
table { border-collapse: collapse; width: 100%; font-size: 13.5px; margin: 6px 0 10px; }
th, td { padding: 5px 9px; border-bottom: 1px solid #e8ebf0; text-align: left; vertical-align: top; }
th { background: #eef1f6; font-weight: 600; font-size: 12.5px; color: #3a4558; position: sticky; top: 0; }
td.n, th.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.pooled td { font-weight: 600; background: #f7f9fc; }
td.bad { background: #fdeaea; color: #b82424; font-weight: 700; }
.tag { display: inline-block; font-size: 11px; font-weight: 700; padding: 1px 6px; border-radius: 4px; margin-left: 4px; }
.tag.standin { background: #ffe3c2; color: #9a4a00; } .tag.ok { background: #d9f2e3; color: #17653c; }
.tag.fail { background: #fbd5d5; color: #a11d1d; } .tag.na { background: #e6e9ef; color: #545d6e; }
img.fig { width: 100%; max-width: 1150px; display: block; margin: 6px 0; }
.note { color: #4a5365; background: #f6f8fb; border-left: 4px solid #9fb1cc; padding: 7px 12px; margin: 8px 0; font-size: 14px; }
.warn { border-left-color: #e59a3c; background: #fff6ea; }
.grid { display: flex; flex-wrap: wrap; gap: 10px; }
.thumb { width: 128px; background: #f6f8fb; border: 1px solid #e3e7ee; border-radius: 6px; padding: 5px; font-size: 11.5px;
         text-align: center; line-height: 1.3; }
.thumb img { max-width: 100%; height: 120px; object-fit: contain; display: block; margin: 0 auto 3px; background: #20242c; }
h4 { font-size: 14.5px; margin: 14px 0 6px; color: #25324a; } h4 small { color: #6b7487; font-weight: 400; }
.thumb .noimg { height: 120px; display: flex; align-items: center; justify-content: center; color: #8a93a3; font-size: 11.5px;
                text-align: center; background: #eceff4; border-radius: 4px; margin-bottom: 4px; }
.thumb code { font-size: 10.5px; word-break: break-all; color: #44506a; }
code { background: #eef1f6; padding: 1px 4px; border-radius: 3px; font-size: 12.5px; }
nav a { margin-right: 14px; color: #2a5db0; text-decoration: none; } nav a:hover { text-decoration: underline; }
ul.viol { margin: 6px 0; padding-left: 20px; } ul.viol li { color: #a11d1d; margin: 2px 0; }
details summary { cursor: pointer; color: #2a5db0; margin: 6px 0; }
"""
