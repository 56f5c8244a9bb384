"""`awac demo`: the whole pipeline on the embedded default, and its report
(`awac.demo.stage`: the demo stage; `awac.demo.pipeline`: the stages it runs;
`awac.demo.report`: its page)."""
