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

/**
 * The group whose choices each designate an opponent (the schema's `choice.opponent`: Target's),
 * or null. The arena draws each defender's applied choice of it as a line to that attacker.
 */
export function designatingGroup(schema) {
  if (!schema) return null;
  return schema.groups.find((g) => g.choices.length > 0 && g.choices.every((c) => c.opponent !== null && c.opponent !== undefined)) ?? null;
}

/** The index of the largest entry, or -1 for an empty list. */
export function argmax(xs) {
  let best = -1;
  let bv = -Infinity;
  xs.forEach((v, i) => {
    if (v > bv) {
      bv = v;
      best = i;
    }
  });
  return best;
}

/** A defender's nodes of one group (frame.defenders[d].predicted, .applied, ...). */
export function groupNodes(nodes, group) {
  return nodes ? nodes.slice(group.offset, group.offset + group.len) : [];
}
