-- Issue 15 (DESIGN §4): the scan-only baseline and the observed outlier fraction of each label.
-- The per-sample inlier flags live in labels.stats (runs[i].inlier). Labels made before this
-- migration keep NULL here (and no flags): they still list and read, but cannot be exported for
-- training.
ALTER TABLE labels ADD COLUMN self_hessian_covariance BLOB; -- H_self⁻¹: 36 f64, or NULL
ALTER TABLE labels ADD COLUMN outlier_fraction REAL;        -- 1 − inlier fraction, or NULL
