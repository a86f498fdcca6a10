// Reading a model's concept schema (`hello.models[i].schema`, `episode.schema`), the one source
// of what a concept means to the UI: its title, its groups, each discrete node's value, label and
// id key (`choices`), each continuous group's bounds and unit. Nothing here knows a concept by name.

/** The groups of one concept, in node order. */
export function groupsOf(schema, concept) {
  return schema ? schema.groups.filter((g) => g.concept === concept) : [];
}

/** The display title of a concept (its groups' `title`), or its name when the schema lacks it. */
export function conceptTitle(schema, concept) {
  const g = groupsOf(schema, concept)[0];
  return g ? g.title : concept;
}

/**
 * The group an override (or a clear) of `concept` with `opponent` addresses: the concept's group
 * about that opponent, or its only group when it has no `opponent`.
 */
export function groupFor(schema, concept, opponent) {
  const want = opponent ?? null;
  return groupsOf(schema, concept).find((g) => (g.opponent ?? null) === want) ?? null;
}

/** The node (within its discrete group) that an override value selects, or -1. */
export function choiceIndex(group, value) {
  return group.choices.findIndex((c) => sameValue(c.value, value));
}

/** Whether two override values are the same JSON value. */
export function sameValue(a, b) {
  return a === b || JSON.stringify(a) === JSON.stringify(b);
}
