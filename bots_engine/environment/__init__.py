"""The participants: the JITAI dynamics (:mod:`.dynamics`), the cohort simulator (:mod:`.jitai`), the exact
optimum (:mod:`.oracle`), the toy MDPs and the Gymnasium environments."""
