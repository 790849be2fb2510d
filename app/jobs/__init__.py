"""Long work: the database job queue (queue), job kinds (kinds), workers (worker), where jobs run (executors:
local or Ray), and the services that queue jobs (submit, sweeps)."""
