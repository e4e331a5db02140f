#!/bin/sh
# Create the Mosquitto password file for the accounts of config/mosquitto/acl.
#   config/mosquitto/make_passwords.sh [PASSWD_FILE]
# Passwords come from $HANDBUS_DAEMON_PASSWORD, $HANDBUS_OPERATOR_PASSWORD and
# $HANDBUS_VIEWER_PASSWORD, or are asked for. mosquitto_passwd stores salted hashes only.
set -eu
file=${1:-config/mosquitto/passwd}
: > "$file"
chmod 600 "$file"
for account in daemon operator viewer; do
    var=HANDBUS_$(echo "$account" | tr a-z A-Z)_PASSWORD
    eval "password=\${$var:-}"
    if [ -z "$password" ]; then
        printf 'password for %s: ' "$account" >&2
        stty -echo 2>/dev/null || true
        read -r password
        stty echo 2>/dev/null || true
        echo >&2
    fi
    mosquitto_passwd -b "$file" "$account" "$password"
done
echo "wrote $file (accounts: daemon, operator, viewer)" >&2
