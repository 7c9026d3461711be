# Allocation-policy hyperparameters for humanoid: one section per policy, read by
# workers.allocation.load_task_hyperparams and passed to make_policy(name, section, ...).
# Every number carries its source. Table 2 = the paper's appendix A.3 Table 2, row
# "Humanoid"; rules.md#<anchor> = the rule under that anchor in docs/rules.md. These values
# were tuned by the authors for Isaac Gym; retuned values for our MuJoCo tasks go beside
# them (keep both) once the tuning stage has run. Unknown or missing keys are errors
# (workers/allocation/base.py).

random:
  budget: 20000        # rules.md#policy-random budget (humanoid): mean busy humans = budget / T
  std_frac: 0.05       # rules.md#policy-random: std of the busy-human count = 0.05 * H

fd:
  u_thresh: 0.05      # rules.md#policy-hyperparameters FD uncertainty threshold (humanoid)
  r_thresh: 0.5        # rules.md#policy-hyperparameters FD risk threshold
  t_W: 1000            # rules.md#policy-hyperparameters warm-up for fd/n_fd (humanoid)

fe:                    # no warm-up
  u_thresh: 0.05      # rules.md#policy-hyperparameters FD uncertainty threshold (humanoid)

# ft: not run on humanoid (not goal-conditioned; rules.md#paper-grid: FT only on allegro_hand and
# ball_balance), so no hyperparameters here.

n_fd:
  u_thresh: 0.05      # rules.md#policy-hyperparameters FD uncertainty threshold (humanoid)
  r_thresh: 0.5        # rules.md#policy-hyperparameters FD risk threshold
  t_W: 1000            # rules.md#policy-hyperparameters warm-up for fd/n_fd (humanoid)
  p_thresh: 0.4        # rules.md#policy-n-fd: robots with initial p below 0.4 are left off

n_asa:
  u_thresh: 0.18       # Table 2 U_unc^thres
  r_thresh: 0.2       # Table 2 U_risk^thres
  t_W: 2500            # Table 2 t_W
  threshold: 0.23      # Table 2 threshold (marginal gain)
  alpha_S: 0.5        # Table 2 alpha_S
  alpha_U: 0.1        # Table 2 alpha_U
  alpha_K: 10000.0     # paper A.1.3 alpha_K

asa:
  u_thresh: 0.18       # Table 2 U_unc^thres
  r_thresh: 0.2       # Table 2 U_risk^thres
  t_W: 2500            # Table 2 t_W
  threshold: 0.23      # Table 2 threshold (marginal gain)
  alpha_S: 0.5        # Table 2 alpha_S
  alpha_U: 0.1        # Table 2 alpha_U
  alpha_K: 10000.0     # paper A.1.3 alpha_K
  p_hat: current       # rules.md#policy-asa default (reference): refresh to the link's current p
  p_hat_rate: 0.2      # ours: EWMA step, used only with p_hat: outcomes
