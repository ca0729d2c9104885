-- Issue 27 (fewer knobs): `clusters` is a count or "auto", and the flags that "auto" used
-- to expand into (`learn_parts`, `initial_parts`, `registered_start`, `history_refit`,
-- `coverage_refit`) and the options removed with them (`smoothness`, `motion_prior`,
-- `area_prior`, `motion_prediction`, `spatial_weight`) are gone. Stored jobs keep
-- parameters the solver reads: a job that learnt its parts says "auto" (the same slots:
-- "auto" gives 24, or the vertex count if lower, as the expansion did), and the removed
-- fields are dropped.
UPDATE jobs
SET params = json_remove(
    CASE WHEN json_extract(params, '$.learn_parts') THEN json_set(params, '$.clusters', 'auto')
         ELSE params END,
    '$.learn_parts', '$.initial_parts', '$.registered_start', '$.history_refit',
    '$.coverage_refit', '$.smoothness', '$.motion_prior', '$.area_prior',
    '$.motion_prediction', '$.spatial_weight')
WHERE json_valid(params);
