"""Why `certified-invariant` has no certificate on the F-16's JSBSim plant (needs [jsbsim]).

Flies the JSBSim F-16 under the certified hold law with ε-random actions, identifies an
interval model (``identify_f16``, margin 1.0) from the transitions inside ever narrower
boxes around trim (data: ``collect_f16_transitions`` with the hold law as controller), and
tries to build the invariant polytope of the hold law for each.
Prints, per box, the widest interval radii and the outcome. On 2026-12-22 every box
failed with "the uncertainty fixed point diverges" (60 episodes, under a minute). The
stored identified model fails the same way.
"""

import numpy as np

from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.f16_identification import collect_f16_transitions, identify_f16
from safe_explore.envs.f16_model import F16Params, load_identified_model
from safe_explore.filters.certified.invariant_set import (
    SynthesisError,
    synthesise_invariant_polytope,
)

#: (|Δα| deg, |q| deg/s, |Δθ| deg, |Δδe| deg, |ΔV| ft/s) boxes the data are cut to
BOXES = [(7, 8, 8, 4, 170), (4, 5, 5, 3, 60), (2.5, 3, 3, 2, 30)]


def main(episodes: int = 60, seed: int = 0) -> None:
    p = F16Params()
    env = F16AltitudeEnv(p, plant="jsbsim", monitor=False)  # its trim: its law's safe box
    law, rates = env.hold_law, p.actions[:, 0]
    env.close()
    (S, A, S1), meta = collect_f16_transitions(
        p, "jsbsim", episodes, seed, epsilons=(0.1, 0.3, 0.5),
        controller=lambda obs: law.action(obs, 0.0, rates))
    print(f"{len(S)} transitions ({meta['dropped_saturated']} with the servo at a stop "
          "dropped)")
    cases = [("stored identified model", load_identified_model(p))]
    for box in BOXES:
        a, q, th, de, v = box
        keep = ((np.abs(S[:, 1]) <= a) & (np.abs(S[:, 4]) <= q) & (np.abs(S[:, 3]) <= th)
                & (np.abs(S[:, 5]) <= de) & (np.abs(S[:, 2]) <= v))
        cases.append((f"identified inside {box} ({keep.sum()} transitions)",
                      identify_f16((S[keep], A[keep], S1[keep]), p, margin=1.0)))
    for name, model in cases:
        ar = 0.5 * (model.A_hi - model.A_lo)[:6, :6]
        try:
            poly = synthesise_invariant_polytope(model, law)
            outcome = f"polytope of {poly.n_rows} rows"
        except SynthesisError as exc:
            outcome = f"SynthesisError: {exc}"
        print(f"{name}: max rad A = {ar.max():.3f} (q row, α column {ar[4, 1]:.3f}) -> "
              f"{outcome}")


if __name__ == "__main__":
    main()
