#!/usr/bin/env bash
# Make the secrets compose.yaml mounts, in deploy/secrets/ (never committed: .gitignore).
#
#   deploy/make-secrets.sh        # create whatever is missing; existing secrets are kept
#
#   deploy/secrets/zenoh_password_<user>   one random password per zenoh user
#   deploy/secrets/zenoh_users             the router's usrpwd dictionary, "user:password"
#                                          lines, rebuilt from the password files each run
#   deploy/secrets/api_token               the gateway's bearer token (AISLE_API_TOKEN_FILE)
#
# Users: router (its own healthcheck), sim, fleet, hir, hap, gateway, and operator for tools
# on the host (`aisle health`, the compose tests). To change a password, delete its file and
# run this again, then `docker compose up -d --force-recreate`.
#
# compose (without swarm) bind-mounts secret files as they are, ignoring uid/mode: the files
# are world-readable so the containers' unprivileged user can read them, and the directory
# is 0700 so nobody else on the host can.
set -euo pipefail

dir="${AISLE_SECRETS_DIR:-$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/secrets}"
users=(router sim fleet hir hap gateway operator)

random_secret() { head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n'; }

mkdir -p "$dir"
chmod 0700 "$dir"
umask 022
made=0
for user in "${users[@]}"; do
	file="$dir/zenoh_password_$user"
	if [[ ! -s "$file" ]]; then
		random_secret >"$file"
		made=$((made + 1))
	fi
done
if [[ ! -s "$dir/api_token" ]]; then
	random_secret >"$dir/api_token"
	made=$((made + 1))
fi
dictionary="$dir/zenoh_users.tmp"
: >"$dictionary"
for user in "${users[@]}"; do
	password="$(tr -d '\n' <"$dir/zenoh_password_$user")"
	[[ "$password" != *:* ]] || {
		echo "make-secrets: $dir/zenoh_password_$user holds a ':'" >&2
		exit 1
	}
	printf '%s:%s\n' "$user" "$password" >>"$dictionary"
done
mv "$dictionary" "$dir/zenoh_users"
chmod 0644 "$dir"/*
echo "make-secrets: $dir ready ($made new)" >&2
