# Every figure of the paper, as runs of dldsctl.
#
# A figure names its tasks, its variants (algorithm + overrides + legend label), the metric it
# plots and, per profile, its seeds and env-step budget per run: the top-level `profiles` give
# the defaults, a figure's own `profiles` entry may change tasks, seeds or steps. Runs of one
# profile live under results/<profile>/<task>/<variant>/seed-<n>/ and are shared between
# figures: fig7 plots fig2's runs, and the dlds runs (n = 3, k = 5, residual) of fig3-fig6 and
# fig8-fig9 are fig2's. A figure's optional `reference` (a variant's label) is what `dldsctl
# table FIG --aggregate` compares the other variants with; without it, its first plain dLDS.
# A figure's optional `profile` is the one reproduce, plot, table and status use for it
# without --profile (default: lite).
#
# Profiles:
#   paper - the paper's scale: 5 seeds, 1M env steps (10,000 episodes of 100 steps) per run.
#   lite  - fits one 2-core machine in about an hour: 2 seeds, 50k env steps (500 episodes) per
#           run; fig2/fig7 on four of the seven tasks (reach, faucet-open, push, soccer), the
#           ablations on reach and push only. fig2 alone is 40 runs, about 25 minutes.
#   learning - 3 seeds, 200k env steps: the check that dLDS learns (`dlds-vs-ppo`, not a paper
#           figure), run with `dldsctl reproduce dlds-vs-ppo --profile learning`.
#   fidelity - 3 seeds, 300k env steps (3,000 episodes): the two readings of Appendix C's "PPO
#           Mini-Batches 32" (`ppo-reading`), Appendix C's settings against a standard PPO's
#           (`ppo-standard`); not paper figures (docs/ppo-fidelity.md).
#   headline - 3 seeds, 300k env steps, Appendix C's settings: the paper's figures at 3,000
#           episodes on all seven tasks, every run on the compiled minibatch step.
#   lfd - 3 seeds, 100k env steps (1,000 episodes), Appendix C's settings: learning from
#           demonstration (`lfd`, not a paper figure): dLDS and PPO, each from scratch and from
#           10 expert demos (docs/method.md, "Demo-seeded training"; the best of 8 clones and
#           the anchor to it, docs/results.md). `lfd-slow-experts` runs
#           the two tasks whose expert is slow at the headline profile's 3,000 episodes, its
#           demo-seeded variants with wider noise and larger actor steps (docs/results.md);
#           with --profile paper, 3 seeds at the paper's 10,000 episodes.
#   headline-standard - the same runs with a standard PPO's optimisation settings (clip 0.2,
#           minibatches of 64 env steps) for every algorithm alike: a profile's `overrides` apply
#           to every variant of every figure (a variant's own overrides win), and name it.
#           docs/ppo-fidelity.md says why both stand side by side.
#   paper-setting - the paper's most likely setting: Appendix C's settings, one fixed goal
#           variation per run (`goals: fixed`, Metaworld v2's single-task protocol), the paper's
#           1M env steps (10,000 episodes), 3 seeds; fig2 on its four hard tasks and fig5, 10
#           seeds on bin-picking and push (`task_seeds`), where runs learn and the headline turns.
#   ablations - the ablations of §5.2 where the tasks are learnt: headline-standard's runs
#           (`extends`: the same folder, steps, overrides and defaults, so fig2's runs are
#           shared), 5 seeds, on faucet-open and push (the fig3/fig6/fig9 tasks that dLDS
#           learns at 3,000 episodes). The claims (below) are decided under it.
#
# A figure's profile entry may give `task_seeds` ({task: seeds}) for tasks whose seed count
# differs from the profile's.
#
# A profile's `defaults` are keys its committed runs were made with where today's defaults
# differ (they predate the key): they apply to every variant that takes the key without naming
# it. Runs made before equal starting noise started coherent k-step noise at per-step scale 1
# plus a shared offset of 1 (`init_noise: per-step`); a minibatch_size counted decisions.

profiles:
  paper:
    seeds: 5
    steps: 1000000
    defaults: {init_noise: per-step}
  lite:
    seeds: 2
    steps: 50000
    defaults: {init_noise: per-step}
  learning:
    seeds: 3
    steps: 200000
    defaults: {init_noise: per-step}
  fidelity:
    seeds: 3
    steps: 300000
    defaults: {init_noise: per-step, minibatch_unit: decisions}
  headline:
    seeds: 3
    steps: 300000
    overrides: {compile: true}
    defaults: {init_noise: per-step}
  lfd:
    seeds: 3
    steps: 100000
    defaults: {init_noise: per-step}
  headline-standard:
    seeds: 3
    steps: 300000
    overrides: {compile: true, clip: 0.2, minibatch_size: 64}
  paper-setting:
    seeds: 3
    steps: 1000000
    overrides: {compile: true, goals: fixed}
  ablations:
    extends: headline-standard
    seeds: 5

figures:
  fig2:
    title: "Sample efficiency: success rate (Fig. 2)"
    metric: success_rate
    tasks: [faucet-open-v2, reach-v2, soccer-v2, assembly-v2, push-v2, box-close-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [reach-v2, faucet-open-v2, push-v2, soccer-v2]}
      paper-setting: {tasks: [assembly-v2, box-close-v2, bin-picking-v2, push-v2], task_seeds: {bin-picking-v2: 10, push-v2: 10}}
    variants:
      - {algo: ppo, label: PPO}
      - {algo: ppo-multi, label: PPO-Multi}
      - {algo: ndp, label: NDP}
      - {algo: ndp-res, label: NDP-Residual}
      - {algo: dlds, label: "dLDS (n=3)"}

  fig3:
    title: "Global dLDS units vs LDS predicted every decision (O-LDS) (Fig. 3)"
    metric: success_rate
    tasks: [faucet-open-v2, reach-v2, push-v2, assembly-v2]
    profiles:
      lite: {tasks: [reach-v2, push-v2]}
      ablations: {tasks: [faucet-open-v2, push-v2]}
    variants:
      - {algo: dlds, label: dLDS}
      - {algo: olds, label: O-LDS}

  fig4:
    title: "Number of dLDS units n (Fig. 4)"
    metric: success_rate
    tasks: [reach-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [reach-v2]}
      ablations: {tasks: [faucet-open-v2, push-v2]}
    variants:
      - {algo: dlds, overrides: {units: 1}, label: "n=1"}
      - {algo: dlds, label: "n=3"}
      - {algo: dlds, overrides: {units: 5}, label: "n=5"}
      - {algo: dlds, overrides: {units: 10}, label: "n=10"}
      - {algo: dlds, overrides: {units: 20}, label: "n=20"}

  fig5:
    title: "Residual vs no residual (Fig. 5)"
    metric: success_rate
    tasks: [box-close-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [push-v2]}
      paper-setting: {task_seeds: {bin-picking-v2: 10}}
    variants:
      - {algo: dlds, label: "dLDS"}
      - {algo: dlds-nores, label: "dLDS, no residual"}

  fig6:
    title: "Rollout length k (Fig. 6)"
    metric: success_rate
    tasks: [faucet-open-v2, reach-v2, push-v2, assembly-v2]
    profiles:
      lite: {tasks: [reach-v2]}
      ablations: {tasks: [faucet-open-v2, push-v2]}
    variants:
      - {algo: dlds, overrides: {rollout: 1}, label: "k=1"}
      - {algo: dlds, overrides: {rollout: 2}, label: "k=2"}
      - {algo: dlds, label: "k=5"}
      - {algo: dlds, overrides: {rollout: 10}, label: "k=10"}

  fig7:
    title: "Average discounted return (Fig. 7)"
    metric: average_discounted_return
    tasks: [faucet-open-v2, reach-v2, soccer-v2, assembly-v2, push-v2, box-close-v2, bin-picking-v2]
    profiles: {lite: {tasks: [reach-v2, faucet-open-v2, push-v2, soccer-v2]}}
    variants:
      - {algo: ppo, label: PPO}
      - {algo: ppo-multi, label: PPO-Multi}
      - {algo: ndp, label: NDP}
      - {algo: ndp-res, label: NDP-Residual}
      - {algo: dlds, label: "dLDS (n=3)"}

  fig8:
    title: "Number of dLDS units n, more tasks (Fig. 8)"
    metric: success_rate
    tasks: [faucet-open-v2, reach-v2, assembly-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [reach-v2, push-v2]}
      ablations: {tasks: [faucet-open-v2, push-v2]}
    variants:
      - {algo: dlds, overrides: {units: 1}, label: "n=1"}
      - {algo: dlds, label: "n=3"}
      - {algo: dlds, overrides: {units: 5}, label: "n=5"}
      - {algo: dlds, overrides: {units: 10}, label: "n=10"}
      - {algo: dlds, overrides: {units: 20}, label: "n=20"}

  fig9:
    title: "Residual vs none for dLDS and NDP (Fig. 9)"
    metric: success_rate
    tasks: [faucet-open-v2, reach-v2, push-v2, box-close-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [reach-v2, push-v2]}
      ablations: {tasks: [faucet-open-v2, push-v2]}
    variants:
      - {algo: dlds, label: "dLDS"}
      - {algo: dlds-nores, label: "dLDS, no residual"}
      - {algo: ndp, label: "NDP"}
      - {algo: ndp-res, label: "NDP-Residual"}

  rollout-vs-ppo:
    title: "Rollout length k beside PPO's decision at every step (push; not a paper figure)"
    profile: ablations
    metric: success_rate
    tasks: [push-v2]
    variants:
      - {algo: ppo, label: PPO}
      - {algo: dlds, overrides: {rollout: 1}, label: "dLDS, k=1"}
      - {algo: dlds, overrides: {rollout: 2}, label: "dLDS, k=2"}
      - {algo: dlds, label: "dLDS, k=5"}
      - {algo: dlds, overrides: {rollout: 10}, label: "dLDS, k=10"}

  action-noise:
    title: "Action noise: the marginal std each action number is sampled with (fig2's runs)"
    metric: action_std
    tasks: [faucet-open-v2, reach-v2, soccer-v2, assembly-v2, push-v2, box-close-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [reach-v2, faucet-open-v2, push-v2, soccer-v2]}
      paper-setting: {tasks: [assembly-v2, box-close-v2, bin-picking-v2, push-v2], task_seeds: {bin-picking-v2: 10, push-v2: 10}}
    variants:
      - {algo: ppo, label: PPO}
      - {algo: ppo-multi, label: PPO-Multi}
      - {algo: ndp, label: NDP}
      - {algo: ndp-res, label: NDP-Residual}
      - {algo: dlds, label: "dLDS (n=3)"}

  normalised-return:
    title: "Average discounted return over the scripted expert's (the paper's thresholded measure; fig2's runs)"
    metric: normalised_return
    tasks: [faucet-open-v2, reach-v2, soccer-v2, assembly-v2, push-v2, box-close-v2, bin-picking-v2]
    profiles:
      lite: {tasks: [reach-v2, faucet-open-v2, push-v2, soccer-v2]}
      paper-setting: {tasks: [assembly-v2, box-close-v2, bin-picking-v2, push-v2], task_seeds: {bin-picking-v2: 10, push-v2: 10}}
    variants:
      - {algo: ppo, label: PPO}
      - {algo: ppo-multi, label: PPO-Multi}
      - {algo: ndp, label: NDP}
      - {algo: ndp-res, label: NDP-Residual}
      - {algo: dlds, label: "dLDS (n=3)"}

  dlds-vs-ppo:
    title: "Does dLDS learn? dLDS vs PPO (not a paper figure; profile learning)"
    profile: learning  # what plot, table, status and reproduce use without --profile
    metric: success_rate
    tasks: [reach-v2, faucet-open-v2]
    variants:
      - {algo: ppo, label: PPO}
      - {algo: dlds, label: "dLDS (n=3)"}
  ppo-reading:
    title: "32 minibatches per epoch or minibatches of 32 (Appendix C; not a paper figure; profile fidelity)"
    profile: fidelity
    metric: success_rate
    tasks: [faucet-open-v2, push-v2]
    variants:
      - {algo: ppo, label: "PPO, 32 minibatches"}
      - {algo: ppo, overrides: {minibatches: 156}, label: "PPO, minibatches of 32"}
      - {algo: dlds, overrides: {compile: true}, label: "dLDS, 32 minibatches"}
      - {algo: dlds, overrides: {compile: true, minibatches: 31}, label: "dLDS, minibatches of 32"}
  ppo-vs-standard:
    title: "dldsctl's PPO at Appendix C's settings (compared with a standard PPO in docs/ppo-fidelity.md; profile fidelity)"
    profile: fidelity
    metric: success_rate
    tasks: [faucet-open-v2, reach-v2]
    variants:
      - {algo: ppo, label: "PPO (dldsctl)"}
  ppo-standard:
    title: "Appendix C's PPO settings or a standard PPO's (clip 0.2, 64-sample minibatches)"
    profile: fidelity
    metric: success_rate
    tasks: [faucet-open-v2, push-v2]
    variants:
      - {algo: ppo, label: "PPO, Appendix C"}
      - {algo: ppo, overrides: {clip: 0.2, minibatch_size: 64}, label: "PPO, standard"}
      - {algo: dlds, overrides: {compile: true}, label: "dLDS, Appendix C"}
      - {algo: dlds, overrides: {compile: true, clip: 0.2, minibatch_size: 64}, label: "dLDS, standard"}
  lfd:
    title: "Learning from 10 demonstrations: dLDS and PPO, from scratch and demo-seeded"
    profile: lfd
    metric: success_rate
    reference: "dLDS + 10 demos"  # what `table lfd --aggregate` compares the others with
    tasks: [assembly-v2, push-v2, box-close-v2, bin-picking-v2]
    variants:
      - {algo: ppo, label: PPO}
      - {algo: ppo, overrides: {demos: 10, bc_candidates: 8, demo_anchor: 1, selection_episodes: 50, selection_noise: true}, label: "PPO + 10 demos"}
      - {algo: dlds, label: "dLDS (n=3)"}
      - {algo: dlds, overrides: {demos: 10, bc_candidates: 8, demo_anchor: 1, selection_episodes: 50, selection_noise: true, exploration: independent}, label: "dLDS + 10 demos"}
  lfd-slow-experts:
    title: "Demo-seeded RL where the expert is slow: box-close and bin-picking"
    profile: headline
    metric: success_rate
    reference: "dLDS + 10 demos"
    tasks: [box-close-v2, bin-picking-v2]
    profiles: {paper: {seeds: 3}}  # 10,000 episodes: --profile paper
    variants:
      - {algo: ppo, label: PPO}
      - {algo: ppo, overrides: {demos: 10, demo_log_std: -3, demo_lr_scale: 0.1}, label: "PPO + 10 demos"}
      - {algo: dlds, label: "dLDS (n=3)"}
      - {algo: dlds, overrides: {demos: 10, demo_log_std: -3, demo_lr_scale: 0.1}, label: "dLDS + 10 demos"}

# The paper's claims (§5.1, §5.2 and the captions of its figures), each decided by `dldsctl
# claims` under every profile of `claim_profiles` (docs/method.md, "Deciding the paper's
# claims"). A claim reads its figure's runs: its `subject` (a variant's label) stands in its
# `relation` (ahead, behind, level; fails, learns) to the variants `against` (for fails and
# learns: the variants whose runs show that the task is learnable) on its `tasks` (default:
# the figure's under the profile), by its `measure`: final (training success of the last 3
# iterations), efficiency (the area under the training-success curve, normalised to [0, 1]) or
# return (the average discounted return of the last 3 iterations).
claim_profiles: [headline, headline-standard, paper-setting, ablations]

claims:
  - id: headline
    quote: "dLDS Policy outperforms the other baselines consistently across all tasks"
    source: "§5.1"
    figure: fig2
    subject: "dLDS (n=3)"
    relation: ahead
    against: [PPO, PPO-Multi, NDP, NDP-Residual]
    measure: final
  - id: sample-efficiency
    quote: "significantly more sample-efficient than baselines on several environments"
    source: "Fig. 2"
    figure: fig2
    subject: "dLDS (n=3)"
    relation: ahead
    against: [PPO, PPO-Multi, NDP, NDP-Residual]
    measure: efficiency
  - id: returns
    quote: "our novel dLDS policy is able to consistently outperforms baseline algorithms"
    source: "Fig. 7 (average discounted return)"
    figure: fig2
    subject: "dLDS (n=3)"
    relation: ahead
    against: [PPO, PPO-Multi, NDP, NDP-Residual]
    measure: return
  - id: ahead-beyond-easy
    quote: "for other tasks, dLDS policy outperforms other algorithms"
    source: "§5.1"
    figure: fig2
    subject: "dLDS (n=3)"
    relation: ahead
    against: [PPO, PPO-Multi, NDP, NDP-Residual]
    measure: final
    tasks: [soccer-v2, assembly-v2, push-v2, box-close-v2, bin-picking-v2]
  - id: ndp-level-easy
    quote: "For the tasks 'faucet-open-v2' and 'reach-v2', both NDP and dLDS Policy have similar performance"
    source: "§5.1"
    figure: fig2
    subject: NDP
    relation: level
    against: ["dLDS (n=3)"]
    measure: final
    tasks: [faucet-open-v2, reach-v2]
  - id: ppo-competitive
    quote: "PPO is competitive for task 'push-v2' and 'soccer-v2'"
    source: "§5.1"
    figure: fig2
    subject: PPO
    relation: level
    against: ["dLDS (n=3)"]
    measure: final
    tasks: [push-v2, soccer-v2]
  - id: ppo-does-not-scale
    quote: "However, its performance does not scale to other tasks"
    source: "§5.1"
    figure: fig2
    subject: PPO
    relation: behind
    against: ["dLDS (n=3)"]
    measure: final
    tasks: [faucet-open-v2, reach-v2, assembly-v2, box-close-v2, bin-picking-v2]
  - id: ppo-multi-above-ppo
    quote: "Multi-PPO is comparatively better than PPO"
    source: "§5.1"
    figure: fig2
    subject: PPO-Multi
    relation: ahead
    against: [PPO]
    measure: final
  - id: ppo-multi-fails
    quote: "but fails to learn the tasks 'faucet-open-v2' and 'assembly-v2'"
    source: "§5.1"
    figure: fig2
    subject: PPO-Multi
    relation: fails
    against: [PPO, NDP, NDP-Residual, "dLDS (n=3)"]
    measure: final
    tasks: [faucet-open-v2, assembly-v2]
  - id: ndp-behind-hard
    quote: "its performance in harder tasks ('assembly-v2', 'box-close-v2' and 'bin-picking-v2') is significantly lower than that of the dLDS Policy"
    source: "§5.1"
    figure: fig2
    subject: NDP
    relation: behind
    against: ["dLDS (n=3)"]
    measure: final
    tasks: [assembly-v2, box-close-v2, bin-picking-v2]
  - id: ndp-res-level-easy
    quote: "NDP-Residual shows comparative performance to NDP and dLDS in tasks 'faucet-open-v2' and 'reach-v2'"
    source: "§5.1"
    figure: fig2
    subject: NDP-Residual
    relation: level
    against: [NDP, "dLDS (n=3)"]
    measure: final
    tasks: [faucet-open-v2, reach-v2]
  - id: ndp-res-above-ndp
    quote: "NDP-Residual outperforms the vanilla-NDP algorithm in other tasks except 'assembly-v2'"
    source: "§5.1"
    figure: fig2
    subject: NDP-Residual
    relation: ahead
    against: [NDP]
    measure: final
    tasks: [soccer-v2, push-v2, box-close-v2, bin-picking-v2]
  - id: ndp-fail-assembly
    quote: "'assembly-v2', where both the algorithms fail to learn anything meaningful"
    source: "§5.1"
    figure: fig2
    subject: [NDP, NDP-Residual]
    relation: fails
    against: [PPO, PPO-Multi, "dLDS (n=3)"]
    measure: final
    tasks: [assembly-v2]
  - id: olds-behind
    quote: "dLDS policy is easily able to outperform the O-LDS policy"
    source: "§5.2.1, Fig. 3"
    figure: fig3
    subject: dLDS
    relation: ahead
    against: [O-LDS]
    measure: final
  - id: n3-best
    quote: "across our evaluation tasks, n = 3 consistently achieves the highest performance"
    source: "§5.2.2, Fig. 4"
    figure: fig4
    subject: "n=3"
    relation: ahead
    against: ["n=1", "n=5", "n=10", "n=20"]
    measure: final
  - id: n1-enough-simple
    quote: "For simpler tasks like 'faucet-open-v2' and 'reach' even a single dLDS based policy was simple enough to achieve high performance"
    source: "Fig. 4"
    figure: fig4
    subject: "n=1"
    relation: level
    against: ["n=3"]
    measure: final
    tasks: [faucet-open-v2, reach-v2]
  - id: n-any-easy
    quote: "For the task 'faucet-open-v2' and 'reach-v2' all the version of our policy (num_lds=1, 3, 5, 10, 20) are competitive"
    source: "Fig. 8"
    figure: fig8
    subject: "n=3"
    relation: level
    against: ["n=1", "n=5", "n=10", "n=20"]
    measure: final
    tasks: [faucet-open-v2, reach-v2]
  - id: n1-fails-complex
    quote: "cannot learn to perform a complex task like 'bin-picking-v2' or 'assembly-v2'"
    source: "§5.2.2"
    figure: fig8
    subject: "n=1"
    relation: fails
    against: ["n=3", "n=5", "n=10", "n=20"]
    measure: final
    tasks: [bin-picking-v2, assembly-v2]
  - id: modest-bank-complex
    quote: "for complex tasks like 'assembly-v2' and 'bin-picking-v2' ... access to a modest bank of dLDS's improves performance"
    source: "Fig. 8"
    figure: fig8
    subject: "n=3"
    relation: ahead
    against: ["n=1"]
    measure: final
    tasks: [assembly-v2, bin-picking-v2]
  - id: n20-behind
    quote: "having a very high number of dLDS's (e.g., 20) makes the policy too complex, and hence its performance is affected"
    source: "§5.2.2"
    figure: fig8
    subject: "n=20"
    relation: behind
    against: ["n=3"]
    measure: final
  - id: k5-best
    quote: "a rollout length of 5 performs best across tasks"
    source: "Fig. 6"
    figure: fig6
    subject: "k=5"
    relation: ahead
    against: ["k=1", "k=2", "k=10"]
    measure: final
  - id: residual-dlds-efficiency
    quote: "including a residual term significantly improves the sample efficiency ... of the dLDS policy"
    source: "§5.2.3, Fig. 5"
    figure: fig5
    subject: dLDS
    relation: ahead
    against: ["dLDS, no residual"]
    measure: efficiency
  - id: residual-dlds-final
    quote: "including a residual term significantly improves the ... performance of the dLDS policy"
    source: "§5.2.3, Fig. 5"
    figure: fig5
    subject: dLDS
    relation: ahead
    against: ["dLDS, no residual"]
    measure: final
  - id: residual-range-dlds
    quote: "adding a residual term ... can improve performance substantially on a range of tasks"
    source: "§5.2.3, Fig. 9 (dLDS)"
    figure: fig9
    subject: dLDS
    relation: ahead
    against: ["dLDS, no residual"]
    measure: final
  - id: residual-range-ndp
    quote: "adding a residual term ... for both dLDS and or NDP – can improve performance substantially on a range of tasks"
    source: "§5.2.3, Fig. 9 (NDP)"
    figure: fig9
    subject: NDP-Residual
    relation: ahead
    against: [NDP]
    measure: final
  - id: residual-ndp-hard
    quote: "showing similar improvements over NDP on the 'box-close-v2'. and 'bin-picking-v2' tasks"
    source: "§5.2.3"
    figure: fig9
    subject: NDP-Residual
    relation: ahead
    against: [NDP]
    measure: final
    tasks: [box-close-v2, bin-picking-v2]
