"""One APIRouter per resource: scenes, jobs, queries (regions, objects, localize), topomap,
plan, frames."""
